"""gridmap"""
