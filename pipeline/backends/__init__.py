"""pipeline/backends"""
