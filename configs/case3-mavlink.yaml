# Case 3 flown over MAVLink at 50 Hz: case3.yaml's formation, graph, drift (71), faults (72)
# and law (51), with a boundary layer sized for the sampled loop instead of 1e-3.
# epsilon 0.25 keeps the loop linear under CPU load (thinner layers, down to `check`'s
# 0.0955, chatter against vehicle-sim's attitude loop and telemetry age); lead 0.1 s
# measures the bearings one velocity lag ahead; integral 3 removes the steady error the
# wider layer leaves. Measured: benchmarks/results/2026-12-15-43afeca/.
name: case3-mavlink
dimension: 2
altitude: 10.0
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
  gain: 10.0                        # Gamma, the paper's; (40) asks >= 9.007
  epsilon: 0.25                     # sized for 50 Hz (see above), not the paper's 1e-3
  bound: "1 + t/(t+1)"              # Q(t)
  c: 1.2                            # (39) holds with c = 1.2
control:
  rate_hz: 50
  max_speed: 5.0                    # m/s, a drone's realistic limit
  tolerance: 0.15                   # held ~0.035 m with this tuning; the rest is margin for a busy machine
  link_timeout: 1.0
  grace: 5.0
  lead: 0.1                         # s: bearings from positions predicted by the vehicle's velocity lag
  integral: 3.0                     # k_I, 1/s: takes out the steady error of the wider layer
simulation:
  nonlinearity: ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"]          # (71)
  fault: ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"]  # (72)
  delay: 0.0
  vehicle_model: paper             # model (3), 0.1 s lag: `check` predicts ~0.03 m
vehicles:
  base_port: 14540
  px4_base_port: 14580
bus:
  prefix: gcs_bearing/case3-mavlink
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
