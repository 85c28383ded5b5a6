"""TCTrack (vision4robotics/TCTrack, CVPR 2022) in the toolkit: network, export, reference.

- ``model``: the network with TCTrack's state-dict keys, split into the three tracking steps.
- ``transformer``, ``grader``: its temporal contextual transformer and heads.
- ``settings``: TCTrack's tracking constants and rules (``experiments/TCTrack/config.yaml``).
- ``random_init``: seeded random weights that carry signal in every part, for checks.
- ``export``: the three graphs and their manifest; ``verify``: graphs against PyTorch.
- ``reference``: a PyTorch tracker that follows TCTrack's own ``TCTrackTracker``.
"""
