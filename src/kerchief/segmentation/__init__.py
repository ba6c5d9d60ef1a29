"""kerchief.segmentation"""
