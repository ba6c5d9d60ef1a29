"""Parameters of the classical segmenter's first-frame (and re-) initialisation."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class InitParams:
    side_px: int = 256  # GrabCut runs on the frame (or box crop) scaled to this longest side
    iterations: int = 5  # GrabCut iterations of the chosen start
    probe_iterations: int = 1  # ... of which every start runs this many before the choice
    flood_step: float = 5.0  # CIELAB levels allowed between neighbouring background pixels
    border_frac: float = 0.0  # certain-background ring, fraction of the shorter side (>= 1 px)
    box_pad: float = 0.08  # margin around a box, fraction of its longer side
    core_frac: float = 0.03  # "core": unflooded pixels this deep (fraction of the shorter side)
    min_core_frac: float = 0.01  # a core below this share of the frame: the flood leaked
    hole_frac: float = 0.15  # enclosed holes smaller than this fraction of the mask are filled
    edge_levels: float = 6.0  # the flood never enters pixels whose edge strength exceeds this
    min_box_cover: float = 0.15  # a box prompt's mask covers at least this share of the box
    side_reach: float = 0.15  # ... and comes this close (share of the box) to its sides
    min_box_sides: int = 3  # ... on at least this many of the four sides
    seal_px: int = 3  # the sealed flood closes gaps in the edges up to this wide
    min_seal_gain: float = 0.05  # ... and is tried when it leaves this much more of the box
    max_sealed_surround: float = 0.5  # ... standing in for the flood only when what it adds
    #   is at most this much coloured like the surroundings (cloth, not table behind a line)
    contrast_margin: float = 1.5  # a later hypothesis wins only with this much more contrast
    max_skin_share: float = 0.3  # more skin-coloured box than this: the garment is skin-coloured
    min_skin_dropped: float = 0.5  # the skin hint may only drop what is mostly skin-coloured
    max_skin_drop: float = 0.4  # ... and at most this share of the plain box start's mask
    surround_quantile: float = 0.1  # "like the surroundings": as likely as 90 % of them
    full_box_cover: float = 0.72  # a mask covering this much of its box ...
    max_surround_share: float = 0.2  # ... may be at most this much like the surroundings
    min_valid_depth: float = 0.2  # depth is used when at least this fraction of pixels has it
    morph_px: int = 5
