# Case 1 (CASES.md: two hexagons hinged on the leader edge, 3D, eight followers,
# lambda_min(B_ff) ~ 0.056) made flyable over MAVLink at 100 Hz: the same formation,
# graph, drift (67), faults (68), law (9) and k_f = 20 as configs/case1.yaml, with the
# boundary layer delta of our regularised (9) sized for the rate instead of 0.03.
#
# Inside the layer the per-edge gain of R zeta/max(||zeta||, delta)^2 is k_f + R/delta^2:
# ~2200/s at delta = 0.03, far too stiff for a 100 Hz loop with a 0.1 s velocity lag
# (`check`'s sampled-loop rule asks delta >= 0.142 at 100 Hz). control.lead = 0.1 s
# measures the bearings at positions predicted one velocity lag ahead (see
# configs/case3-mavlink.yaml). Measured against vehicle-sim (in memory, faults and drift
# on, 40 s; final ||xi||, mean of the last 10 s, largest of the last 10 s):
#   (9)  k_f 20, lead 0.1:  delta 0.06 -> 1.0 / 0.90 / 1.15 (chatters), 0.1 -> 0.86 / 0.54,
#                           0.15 -> 0.23 / 0.34 / 0.59 (40 s); but over 60 s 0.15 goes unstable
#                           while R(t) = 1 + sin^2(t/10) > ~1.6 (t ~ 9-22 s, 40-53 s): 0.13 / 0.74 / 1.08
#                           0.2 (this file, 60 s) -> 0.29 / 0.30 / 0.47; over UDP 0.20-0.22 / 0.30-0.36 / 0.45-0.51
#                           (and 0.8-1.0 m swings near t = 15 and 45 s, where the drift (67) peaks;
#                           continuous time with no lag at delta 0.2 swings to 0.6 m too: delta, not
#                           the rate, sets it: at 200 Hz the same 0.22 / 0.46)
#   (9)  k_f 20, lead 0:    delta 0.15 -> 0.92 / 1.23 / 2.2, delta 0.3 -> 1.1 / 0.94 / 1.4
#   (51) Gamma 10, lead 0.1: eps 0.1 -> ~1.0 / 0.66; and (51)'s collision-free condition (39)
#        fails for the paper's starts (||xi(0)|| = 10.3 > 0.35), so `check` refuses it
# The weak mode of B_ff (small lambda_min) limits accuracy, and the error swings with the
# period of the faults (68), so case 1 is much harder to fly than case 3.
name: case1-mavlink
dimension: 3
agents:
  - {id: 1,  role: leader,   target: [2.0, 1.0, 11.0]}
  - {id: 2,  role: leader,   target: [4.0, 1.0, 11.0]}
  # case1.yaml shifted up 5 m (z + 5), so that no vehicle starts on vehicle-sim's ground
  # (z = 0: agents 4 and 9 start there in the paper); bearings and B_ff are unchanged.
  - {id: 3,  role: follower, target: [5.0, 1.0, 9.267949192431],  initial: [5.0, 1.0, 6.0]}
  - {id: 4,  role: follower, target: [4.0, 1.0, 7.535898384862], initial: [4.0, 2.0, 5.0]}
  - {id: 5,  role: follower, target: [2.0, 4.464101615138, 11.0],  initial: [3.0, 2.0, 13.0]}
  - {id: 6,  role: follower, target: [4.0, 4.464101615138, 11.0],  initial: [3.0, 5.0, 9.0]}
  - {id: 7,  role: follower, target: [1.0, 2.732050807569, 11.0],  initial: [1.0, 0.0, 12.0]}
  - {id: 8,  role: follower, target: [1.0, 1.0, 9.267949192431],  initial: [3.0, -1.0, 8.0]}
  - {id: 9,  role: follower, target: [2.0, 1.0, 7.535898384862], initial: [4.0, -3.0, 5.0]}
  - {id: 10, role: follower, target: [5.0, 2.732050807569, 11.0],  initial: [7.0, 0.0, 7.0]}
# M = 18: both hexagons' perimeters without the leader-leader edge, plus a fan from
# the leaders (a hexagon with only its long diagonals would be flexible: B_ff singular).
edges: [[2, 10], [10, 6], [6, 5], [5, 7], [7, 1], [2, 3], [3, 4], [4, 9], [9, 8], [8, 1],
        [1, 10], [1, 6], [2, 5], [2, 7], [1, 3], [1, 4], [2, 9], [2, 8]]
protocol:
  law: fault_tolerant               # (9) with our boundary layer: R zeta / max(||zeta||, delta)^2
  gain: 20.0                        # k_f, the paper's value
  delta: 0.2                        # sized for 100 Hz and R(t) up to 2 (see above), not 0.03
  bound: "1 + sin(t/10)**2"         # R(t) = phi~^2 + f~^2, (10)/(69), non-negative (CASES.md)
control:
  rate_hz: 100
  max_speed: 5.0
  tolerance: 0.5                    # the sampled loop's swing reaches ~0.6 m (see above)
  link_timeout: 1.0
  grace: 5.0
  lead: 0.1                         # s: bearings from positions predicted by the vehicle's velocity lag
simulation:
  nonlinearity:                     # phi_i, eq. (67)
    - "sin(i*px*pi/10)*sin(t/10)/3"
    - "-sin(i*py*pi/10)*sin(t/10)/3"
    - "cos(i*pz*pi/10)*sin(t/10)/3"
  fault:                            # f_i, eq. (68)
    - "sin(t+(i-1)*pi/15)/3"
    - "cos(t+(i-1)*pi/15)/3"
    - "-cos(t+(i-1)*pi/15)/3"
  delay: 0.0
vehicles:
  base_port: 14540
  sim_base_port: 14580
bus:
  prefix: gcs_bearing/case1-mavlink
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
