"""kerchief.capture"""
