# Case 1 of the paper (section V-A): law (9), 3D, two stationary leaders and eight
# followers forming two regular hexagons of side 2 hinged on the leader edge 1-2, one in
# the plane z = 6 and one in y = 1 (the paper gives no p* or graph); lambda_min(B_ff) ~ 0.0563.
# delta 0.03 is for the offline model; configs/case1-mavlink.yaml is the flyable variant.
name: case1
dimension: 3
agents:
  - {id: 1,  role: leader,   target: [2.0, 1.0, 6.0]}
  - {id: 2,  role: leader,   target: [4.0, 1.0, 6.0]}
  # z = 4.267949 is 6 - sqrt(3), z = 2.535898 is 6 - 2 sqrt(3); y likewise with 1 + sqrt(3), 1 + 2 sqrt(3)
  - {id: 3,  role: follower, target: [5.0, 1.0, 4.267949192431123],  initial: [5.0, 1.0, 1.0]}
  - {id: 4,  role: follower, target: [4.0, 1.0, 2.5358983848622456], initial: [4.0, 2.0, 0.0]}
  - {id: 5,  role: follower, target: [2.0, 4.464101615137754, 6.0],  initial: [3.0, 2.0, 8.0]}
  - {id: 6,  role: follower, target: [4.0, 4.464101615137754, 6.0],  initial: [3.0, 5.0, 4.0]}
  - {id: 7,  role: follower, target: [1.0, 2.732050807568877, 6.0],  initial: [1.0, 0.0, 7.0]}
  - {id: 8,  role: follower, target: [1.0, 1.0, 4.267949192431123],  initial: [3.0, -1.0, 3.0]}
  - {id: 9,  role: follower, target: [2.0, 1.0, 2.5358983848622456], initial: [4.0, -3.0, 0.0]}
  - {id: 10, role: follower, target: [5.0, 2.732050807568877, 6.0],  initial: [7.0, 0.0, 2.0]}
# M = 18: both hexagons' perimeters without the leader-leader edge, plus a fan from
# the leaders (a hexagon with only its long diagonals would be flexible: B_ff singular).
edges: [[2, 10], [10, 6], [6, 5], [5, 7], [7, 1], [2, 3], [3, 4], [4, 9], [9, 8], [8, 1],
        [1, 10], [1, 6], [2, 5], [2, 7], [1, 3], [1, 4], [2, 9], [2, 8]]
protocol:
  law: fault_tolerant               # (9) with our boundary layer: R zeta / max(||zeta||, delta)^2
  gain: 20.0                        # k_f, the paper's value; (23) is sufficient and fails here (see check)
  delta: 0.03                       # boundary layer of the regularised (9) (not in the paper)
  # R(t) = phi~(t)^2 + f~^2, eq. (10)/(69). The paper writes ||phi_i|| <= sin(t/10), which is
  # negative for t in (10 pi, 20 pi); each component of (67) is at most |sin(t/10)|/3, so
  # ||phi_i|| <= |sin(t/10)| and R = 1 + sin(t/10)^2 is a valid, non-negative bound.
  bound: "1 + sin(t/10)**2"
control:
  rate_hz: 50
  max_speed: 5.0
  tolerance: 0.05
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
bus:
  prefix: gcs_bearing/case1
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
