"""Policies for the GAFD environment: the paper's baseline, random, an exhaustive oracle, MaskablePPO."""
