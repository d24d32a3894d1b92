"""Baseline parts that keep lcdzoo usable without heavy plugins: the SeqSLAM-style ``thumbnail``."""
