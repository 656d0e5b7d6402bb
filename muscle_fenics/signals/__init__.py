"""Activation signals: sources, EMG processing, live feeds, OpenSim files."""
