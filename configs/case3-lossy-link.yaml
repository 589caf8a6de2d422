# Case 3 for a lossy, delayed link (20 % loss, 50 ms latency, 20 ms jitter each way):
# case3-mavlink's formation, graph, drift, faults, law, Gamma and tolerance, plus latency
# prediction (latency: auto, velocity_lag 0.1 s), the layer and lead the predicted loop
# tolerates (epsilon 0.3, lead 0.04 s) and the integral term. The predictor needs the
# latency right to ~20 ms, so it is measured by TIMESYNC, not declared.
# Measured: benchmarks/results/2026-12-14-cb630f2/.
name: case3-lossy-link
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
  epsilon: 0.3                      # wider than case3-mavlink: the loop has ~120 ms more dead time
  bound: "1 + t/(t+1)"              # Q(t)
  c: 1.2                            # (39) holds with c = 1.2
control:
  rate_hz: 50
  max_speed: 5.0                    # m/s, a drone's realistic limit
  tolerance: 0.15                   # the sampled loop's floor is ~0.1 m at 50 Hz on vehicle-sim
  link_timeout: 1.0
  grace: 5.0
  lead: 0.04                        # s: ahead of the predicted position (see above)
  latency: auto                     # predict across half of each link's TIMESYNC round trip
  velocity_lag: 0.1                 # s: the vehicles' velocity response the predictor replays through
  integral: 3.0                     # k_I, 1/s: takes out the steady error the wide layer leaves
simulation:
  nonlinearity: ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"]          # (71)
  fault: ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"]  # (72)
  delay: 0.0
  vehicle_model: paper             # model (3), 0.1 s lag: `check` predicts ~0.03 m
vehicles:
  base_port: 14540
  px4_base_port: 14580
bus:
  prefix: gcs_bearing/case3-lossy-link
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
