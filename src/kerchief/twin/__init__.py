"""The synthetic twin: composes control, sim and a renderer into a D435-like rig with
ground truth. Nothing below it imports it."""
