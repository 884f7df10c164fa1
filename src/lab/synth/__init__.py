"""The lab's synthetic data sets, one subpackage each (importing one does not import the other).

- :mod:`lab.synth.dataset1`: the synthetic RGB-D Dataset-1 (ray-cast strawberry clusters as a
  Realsense D435i sees them, in P1's Dataset-1 on-disk layout); params.yaml section ``synth``.
- :mod:`lab.synth.dataset2`: the semi-synthetic Dataset-2 (pictures rendered from the real
  StrawDI key-point layouts at P2's three illumination levels); params.yaml section ``synth2``.
"""
