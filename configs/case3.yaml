# Case 3 of the paper (section V-C): law (51)+(52), 2D, two leaders and four followers
# forming four equilateral triangles (a triangle of side 12 cut into four of side 6, the
# leaders at two adjacent midpoints); lambda_min(B_ff) ~ 0.1972. The paper's epsilon
# 1e-3 is for the offline model; configs/case3-mavlink.yaml is the flyable variant.
name: case3
dimension: 2
altitude: 10.0                      # m up; the 2D formation flies level
agents:
  - {id: 1, role: leader,   target: [9.0, 9.0]}
  - {id: 2, role: leader,   target: [9.0, 3.0]}
  - {id: 3, role: follower, target: [14.196152422706632, 6.0],  initial: [13.0685, 5.5896]}
  - {id: 4, role: follower, target: [3.803847577293368, 12.0],  initial: [3.3934, 13.1276]}
  - {id: 5, role: follower, target: [3.803847577293368, 6.0],   initial: [4.4038, 4.9608]}
  - {id: 6, role: follower, target: [3.803847577293368, 0.0],   initial: [4.6524, 0.8485]}
edges: [[3, 1], [1, 4], [4, 5], [5, 6], [6, 2], [2, 3], [1, 5], [5, 2], [1, 6], [2, 4]]
protocol:
  law: continuous                   # (51) with the boundary layer (52)
  gain: 10.0                        # Gamma; (40) asks Gamma >= 2 sqrt(N_f / lambda_min) ~ 9.007
  epsilon: 1.0e-3                   # the paper's epsilon (offline only: too thin for a sampled loop)
  bound: "1 + t/(t+1)"              # Q(t) = phi~(t) + f~, since ||phi_i|| <= t/(t+1), ||f_i|| <= 1
  c: 1.2                            # each follower starts 1.2 m off target: (39) holds with c = 1.2
control:
  rate_hz: 50
  max_speed: 5.0
  tolerance: 0.05
simulation:
  nonlinearity: ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"]          # (71)
  fault: ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"]  # (72)
  delay: 0.0
  initial_box: [-5.0, 5.0]
vehicles:
  base_port: 14540
bus:
  prefix: gcs_bearing/case3
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
