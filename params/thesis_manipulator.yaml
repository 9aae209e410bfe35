# The manipulator of Lieskovsky (2020), listing 4.2 (manipulator_setup.m), in the cdpm_twin
# manipulator schema (msg_docs/parameters.md). Cable i runs from frame point A_i to platform
# anchor B_i; cables 1-4 end on body 2 (the lower body), cables 5-8 on body 3 (the upper body,
# at s23*u23 + r_j in body 2's frame). Lengths in m, masses in kg, forces in N.
# Values the thesis does not give are marked "assumed" and chosen so that the thesis's own
# trajectories stay wrench-feasible; change them for a real machine.
/**:
  ros__parameters:
    manipulator:
      name: thesis_lieskovsky_2020
      frame_points:            # A_i in CS1 (world), m
        cable_1: [10.0, 0.0, 8.0]
        cable_2: [10.0, 10.0, 8.0]
        cable_3: [0.0, 10.0, 8.0]
        cable_4: [0.0, 0.0, 8.0]
        cable_5: [10.0, 0.0, 4.0]
        cable_6: [10.0, 10.0, 4.0]
        cable_7: [0.0, 10.0, 4.0]
        cable_8: [0.0, 0.0, 4.0]
      anchor_body: [2, 2, 2, 2, 3, 3, 3, 3]   # body each cable ends on
      platform_anchors:        # r_i in the frame of its own body (CS2 or CS3), m
        cable_1: [0.75, -1.25, 0.0]
        cable_2: [0.75, 1.25, 0.0]
        cable_3: [-0.75, 1.25, 0.0]
        cable_4: [-0.75, -1.25, 0.0]
        cable_5: [1.25, -0.75, 0.0]
        cable_6: [1.25, 0.75, 0.0]
        cable_7: [-1.25, 0.75, 0.0]
        cable_8: [-1.25, -0.75, 0.0]
      prismatic:
        axis: [0.0, 0.0, 1.0]  # u23 in CS2 (unit after normalisation check)
        stroke_min: 2.0        # m, assumed: the range the thesis's simulations use
        stroke_max: 4.0        # m, assumed
        column_length: 4.5     # m, c_l of listing 4.2
      capsule_radii:           # m
        cable: 0.1             # cs_rho
        platform_segment: 0.2  # ps_rho
        column: 0.5            # pc_rho
      cable_length_min: 0.5    # m, assumed
      cable_length_max: 20.0   # m, assumed
      tension_min: 10.0        # N, assumed: keeps cables taut
      tension_max: 3000.0      # N, assumed
      body2:
        mass: 20.0             # kg, assumed
        centre_of_mass: [0.0, 0.0, 0.0]   # in CS2, m
      body3:
        mass: 10.0             # kg, assumed
        centre_of_mass: [0.0, 0.0, 0.0]   # in CS3, m
      gravity: [0.0, 0.0, -9.81]          # in CS1, m/s^2
      rate_limits:             # the actuators' limits the safety monitor enforces
        cable_speed_max: 2.5   # m/s, assumed: above the thesis trajectories' 1.6 m/s at 100 Hz
        stroke_speed_max: 2.5  # m/s, assumed: above trajectory a's 2.0 m/s at 100 Hz
        cable_accel_max: 20.0  # m/s^2, assumed
        stroke_accel_max: 20.0 # m/s^2, assumed
