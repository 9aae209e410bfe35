# A conventional 8-cable robot with a rigid platform (stroke fixed: stroke_min == stroke_max),
# in the same schema as the thesis manipulator, so nothing in cdpm_twin is hard-wired to the
# thesis's numbers. Frame: a 6 m x 4 m x 3 m box; platform: a 0.6 m x 0.2 m x 0.3 m block whose
# bottom face is body 2 and whose top face is body 3 (rigidly joined, s23 = 0.3 m).
# Which corner of the block each cable pulls was chosen by trying all 576 assignments on a
# 3x3x3 grid of poses around the centre (the most poses force-closed and collision-free):
# the straight corner-to-corner assignment is Jacobian-singular here.
/**:
  ros__parameters:
    manipulator:
      name: rigid_8cable_box
      frame_points:            # A_i in CS1, m
        cable_1: [6.0, 0.0, 3.0]
        cable_2: [6.0, 4.0, 3.0]
        cable_3: [0.0, 4.0, 3.0]
        cable_4: [0.0, 0.0, 3.0]
        cable_5: [6.0, 0.0, 0.0]
        cable_6: [6.0, 4.0, 0.0]
        cable_7: [0.0, 4.0, 0.0]
        cable_8: [0.0, 0.0, 0.0]
      anchor_body: [3, 3, 3, 3, 2, 2, 2, 2]   # upper corners to the top face
      platform_anchors:        # in the own body's frame, m
        cable_1: [0.3, 0.1, 0.0]
        cable_2: [-0.3, 0.1, 0.0]
        cable_3: [0.3, -0.1, 0.0]
        cable_4: [-0.3, -0.1, 0.0]
        cable_5: [-0.3, -0.1, 0.0]
        cable_6: [0.3, -0.1, 0.0]
        cable_7: [-0.3, 0.1, 0.0]
        cable_8: [0.3, 0.1, 0.0]
      prismatic:
        axis: [0.0, 0.0, 1.0]
        stroke_min: 0.3        # fixed: a rigid platform
        stroke_max: 0.3
        column_length: 0.3     # the block's central strut
      capsule_radii:
        cable: 0.01
        platform_segment: 0.03
        column: 0.05
      cable_length_min: 0.2
      cable_length_max: 8.0
      tension_min: 5.0
      tension_max: 1500.0
      body2:
        mass: 8.0
        centre_of_mass: [0.0, 0.0, 0.15]
      body3:
        mass: 0.0
        centre_of_mass: [0.0, 0.0, 0.0]
      gravity: [0.0, 0.0, -9.81]
      rate_limits:             # the actuators' limits the safety monitor enforces
        cable_speed_max: 2.5   # m/s, assumed: above the thesis trajectories' 1.6 m/s at 100 Hz
        stroke_speed_max: 2.5  # m/s, assumed: above trajectory a's 2.0 m/s at 100 Hz
        cable_accel_max: 20.0  # m/s^2, assumed
        stroke_accel_max: 20.0 # m/s^2, assumed
