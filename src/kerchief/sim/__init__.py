"""kerchief.sim"""
