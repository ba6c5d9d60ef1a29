"""kerchief.metrics"""
