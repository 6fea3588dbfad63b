"""Pose distances (MSD, MPD, with exact pruning), BOP matching and precision/recall, BOP'24
detection matching and COCO-style AP (detection): pure functions on arrays, used by the protocols
in evaluate/."""
