"""Ground truth → `Measurement`: the dToF simulation (DEPTHOR++ §III-B).

`simulate.py` runs one frame through the stages in one direction: `geometry` (zone iFoV sub-rays
through the extrinsics) → `physics` (reflectance·cosθ/r² returns) → `histogram` (time bins,
pulse, ambient, Poisson) → `peaks` (detection, sub-bin refinement) → `components/` (the
switchable realism components od, sr, ce, ra) → projection into the RGB camera. `state` holds
the per-zone arrays the stages pass along; `baselines/` re-implements the public simulations
(Deltar, MIPI, DVSR, DEPTHOR) as presets. The physics is described in docs/PHYSICS.md.
"""
