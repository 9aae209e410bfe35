# Design study of the thesis manipulator (README, doc/workspace.md): the height of the lower
# frame-point ring (cables 5-8, z = 4 m in the thesis) and the stroke range of the prismatic
# joint ([2, 4] m in the thesis's simulations), every combination.
# Run: cdpm-twin design params/design_study_thesis.yaml --out doc/design_study_thesis
design_study:
  name: thesis_lower_ring_and_stroke_range
  manipulator: thesis_manipulator.yaml
  combine: grid
  parameters:
    lower_ring_height_m: [2.0, 3.0, 4.0, 5.0, 6.0]     # z of frame points 5-8, m (upper ring 8 m)
    stroke_range_m: [[2.0, 3.0], [3.0, 4.0], [2.0, 4.0], [1.0, 4.5]]   # [min, max], m
  sweep:
    resolution_m: 0.5
    bounds_m: [[0.0, 10.0], [0.0, 10.0], [0.0, 8.0]]
    stroke_step_m: 0.5
    orientations: ['0,0,0']
    total_orientation: grid:0.1,0.1,0,3    # phi_x, phi_y in {-0.1, 0, 0.1} rad: 9 orientations
