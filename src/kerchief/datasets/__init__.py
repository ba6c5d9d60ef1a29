"""kerchief.datasets"""
