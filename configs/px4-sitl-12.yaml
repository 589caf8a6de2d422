# Twelve vehicles as PX4 SITL numbers them: agents 1-12 are instances 0-11, sysids 1-12;
# instances 0-9 are heard on 14540-14549, 10 and 11 are reached at 14590 and 14591 from
# 15550 and 15551. Each vehicle spawns on the ground under its start point with its own
# estimator origin; the coordinator maps each into the mission frame from its
# GPS_GLOBAL_ORIGIN. Two leaders and ten followers on a 2 x 5 grid 4 m apart (each sees
# both leaders and its grid neighbours) are flown with case3-mavlink's tuning for a 50 Hz
# loop (lead 0.1 s, integral 3) but a boundary layer twice as thick (epsilon 0.5): a
# follower here sums up to five bearings, not two or three, and at 0.25 the sampled loop
# chatters at about 0.2 m per follower (||xi|| near 0.65 over vehicle-sim, never under the
# 0.5 tolerance); at 0.5 it settles under 0.1.
name: px4-sitl-12
dimension: 2
altitude: 10.0
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}   # PX4 SITL's default home
agents:
  - {id: 1, role: leader, target: [-4.0, 0.0]}
  - {id: 2, role: leader, target: [20.0, 0.0]}
  - {id: 3, role: follower, target: [0.0, 4.0], initial: [-0.14, 4.06]}
  - {id: 4, role: follower, target: [4.0, 4.0], initial: [3.87, 3.93]}
  - {id: 5, role: follower, target: [8.0, 4.0], initial: [7.97, 3.85]}
  - {id: 6, role: follower, target: [12.0, 4.0], initial: [12.10, 3.88]}
  - {id: 7, role: follower, target: [16.0, 4.0], initial: [16.15, 4.00]}
  - {id: 8, role: follower, target: [0.0, 8.0], initial: [0.09, 8.12]}
  - {id: 9, role: follower, target: [4.0, 8.0], initial: [3.96, 8.15]}
  - {id: 10, role: follower, target: [8.0, 8.0], initial: [7.86, 8.06]}
  - {id: 11, role: follower, target: [12.0, 8.0], initial: [11.87, 7.93]}
  - {id: 12, role: follower, target: [16.0, 8.0], initial: [15.97, 7.85]}
edges:
  - [3, 1]
  - [3, 2]
  - [4, 1]
  - [4, 2]
  - [4, 3]
  - [5, 1]
  - [5, 2]
  - [5, 4]
  - [6, 1]
  - [6, 2]
  - [6, 5]
  - [7, 1]
  - [7, 2]
  - [7, 6]
  - [8, 1]
  - [8, 2]
  - [8, 3]
  - [9, 1]
  - [9, 2]
  - [9, 8]
  - [9, 4]
  - [9, 3]
  - [10, 1]
  - [10, 2]
  - [10, 9]
  - [10, 5]
  - [10, 4]
  - [11, 1]
  - [11, 2]
  - [11, 10]
  - [11, 6]
  - [11, 5]
  - [12, 1]
  - [12, 2]
  - [12, 11]
  - [12, 7]
  - [12, 6]
protocol:
  law: continuous
  gain: 10.0
  epsilon: 0.5                        # five bearings per follower: see the header
  bound: "1 + t/(t+1)"
  c: 1.2
control:
  rate_hz: 50
  max_speed: 5.0
  tolerance: 0.5
  link_timeout: 1.0
  grace: 5.0
  lead: 0.1
  integral: 3.0
simulation:
  spawn_layout: start                 # on the ground under each start point
  nonlinearity: ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"]
  fault: ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"]
vehicles:
  frame: own_origin                   # each PX4's local positions are about its own origin
safety:
  min_separation: 1.0
  offboard_loss_action: hold          # set as COM_OBL_RC_ACT = 5 before arming
bus:
  prefix: gcs_bearing/px4sitl12
