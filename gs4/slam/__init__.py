"""The SLAM pipeline: tracker -> predictor -> mapper -> optimiser, tied by :class:`SLAMSystem`."""
