"""kerchief.control"""
