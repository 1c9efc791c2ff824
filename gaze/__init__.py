"""The SmartBody Gaze Controller as batched numpy math: skeletons, gaze keys, the solver.

Pure: no I/O, no clock, no knowledge of BML or the network.
"""
