# The 6-DOF part of thesis simulation a (Lieskovsky 2020, section 4.2.1): body 2 descends at
# (x, y) = (5, 5) m from z = 4.5 m to z = 0.5 m at constant orientation in 200 steps
# (201 poses, 0.02 m a step). The poses have no s23: the stroke is resolved automatically
# (cdpm_twin.analyses.redundancy). Units: m and rad; pose = [x, y, z, phi_x, phi_y, phi_z].
name: thesis_a_6dof
waypoints:
  - pose: [5.0, 5.0, 4.5, 0.0, 0.0, 0.0]
  - pose: [5.0, 5.0, 0.5, 0.0, 0.0, 0.0]
    steps: 200
