"""evaluation/sim"""
