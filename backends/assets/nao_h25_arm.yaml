# Nao H25 V5 torso and left arm: the numbers casml builds its MJCF and URDF from.
# Units: m, rad, kg, kg*m^2, rad/s, N*m.  Frames: x forward, y to the robot's left, z up;
# every joint frame has the torso's orientation at zero joint angles.
# Provenance (per value, see docs/backends.md):
#   urdf   = ros-naoqi/nao_robot, nao_description/urdf/naoV50_generated_urdf/nao.urdf (BSD)
#            (joint origins, axes, limits, velocities, efforts, masses, CoMs, inertias)
#   links  = Aldebaran "H25 - Links - V3.3" (same lengths as the URDF)
#   fk     = forward kinematics of this file at zero joints (derived)
#   prim   = primitive collision/visual sizes; no source gives them (a guess)
# Inertia tensors are about the link's centre of mass, axes parallel to the link
# frame, as URDF <inertia> and MJCF <inertial fullinertia> both expect.
# Inertia order: [ixx, ixy, ixz, iyy, iyz, izz].

torso:
  mass: 1.04956
  com: [-0.00413, 0.0, 0.04342]
  inertia: [0.00308361, 1.43116e-05, -3.30211e-05, 0.0028835, -2.70793e-05, 0.0015924]
  box: {size: [0.10, 0.14, 0.20], center: [-0.005, 0.0, 0.04]}          # prim

joints:   # left arm, root to tip; each joint's child link follows it
  - name: LShoulderPitch
    child: LShoulder
    origin: [0.0, 0.098, 0.100]
    axis: [0, 1, 0]
    limit: [-2.08567, 2.08567]
    velocity: 8.26797
    effort: 1.329
  - name: LShoulderRoll
    child: LBicep
    origin: [0.0, 0.0, 0.0]
    axis: [0, 0, 1]
    limit: [-0.314159, 1.32645]
    velocity: 7.19407
    effort: 1.7835
  - name: LElbowYaw
    child: LElbow
    origin: [0.105, 0.015, 0.0]
    axis: [1, 0, 0]
    limit: [-2.08567, 2.08567]
    velocity: 8.26797
    effort: 1.547
  - name: LElbowRoll
    child: LForeArm
    origin: [0.0, 0.0, 0.0]
    axis: [0, 0, 1]
    limit: [-1.54462, -0.0349066]
    velocity: 7.19407
    effort: 1.532
  - name: LWristYaw
    child: l_wrist
    origin: [0.05595, 0.0, 0.0]
    axis: [1, 0, 0]
    limit: [-1.82387, 1.82387]
    velocity: 24.6229
    effort: 0.4075

links:   # mass, CoM in the link frame, inertia about the CoM (urdf)
  LShoulder:
    mass: 0.09304
    com: [-0.00165, -0.02663, 0.00014]
    inertia: [1.83025e-05, 2.06011e-06, 1.88776e-09, 1.39005e-05, -3.66592e-07, 2.01862e-05]
  LBicep:
    mass: 0.15777
    com: [0.02455, 0.00563, 0.0033]
    inertia: [8.7181e-05, -2.53381e-05, -1.4213e-05, 0.000274712, 4.71439e-07, 0.000241812]
    capsule: {from: [0.0, 0.0, 0.0], to: [0.105, 0.015, 0.0], radius: 0.022}   # prim
  LElbow:
    mass: 0.06483
    com: [-0.02744, 0.0, -0.00014]
    inertia: [5.59588e-06, 4.21e-09, 2.92241e-07, 2.66179e-05, -1.84e-09, 2.76294e-05]
  LForeArm:
    mass: 0.07761
    com: [0.02556, 0.00281, 0.00076]
    inertia: [2.46746e-05, 3.23152e-06, 1.58221e-06, 3.83837e-05, 1.39194e-07, 3.59708e-05]
    capsule: {from: [0.0, 0.0, 0.0], to: [0.05595, 0.0, 0.0], radius: 0.020}  # prim
  l_wrist:   # includes the hand
    mass: 0.18533
    com: [0.03434, -0.00088, 0.00308]
    inertia: [6.86477e-05, 1.15465e-07, -2.87254e-06, 0.000135756, 2.67539e-06, 0.000133228]
    box: {size: [0.07, 0.035, 0.045], center: [0.035, 0.0, -0.005]}          # prim

end_effector:   # the NAOqi "LArm" effector: a fixed frame on l_wrist (urdf, links)
  name: l_gripper
  parent: l_wrist
  origin: [0.05775, 0.0, -0.01231]

reference:
  zero_pose_effector: [0.2187, 0.1130, 0.08769]   # fk, in the torso frame
  arm_mass: 0.57858                               # sum of the five arm links
