"""sonarslam"""
