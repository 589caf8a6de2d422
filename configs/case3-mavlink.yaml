# Case 3 (CASES.md) made flyable over MAVLink: the same formation, graph, drift
# (71) and faults (72) as configs/case3.yaml, with a boundary layer sized for a
# 50 Hz sampled loop instead of the paper's epsilon = 1e-3.
#
# Why epsilon = 0.1 and lead = 0.1 s at 50 Hz: inside the layer (52) the loop gain is
# 1 + Gamma Q / epsilon per edge. The sampled loop (zero-order hold at 1/rate_hz, the
# vehicle's velocity lag ~0.1 s, the turn of its velocity direction, telemetry age, 5 m/s
# limit) chatters when that gain is too big, and too wide a layer leaves a steady error
# (drift and faults are only rejected by Gamma Q zeta / epsilon). CASES.md's ZOH + lag
# model gives ||xi|| ~ 0.085 at epsilon 0.1 and `check` accepts epsilon >= 0.0955, but
# vehicle-sim adds model (3)'s attitude loop (<= 6 rad/s, 20 ms) and telemetry age, and
# without compensation epsilon 0.1 .. 0.2 limit-cycles (||xi|| ~ 0.4-0.7, commands flipping
# at +-5 m/s); 0.25 is the thinnest layer that does not, with ||xi|| ~ 0.11-0.2.
# control.lead = 0.1 s measures the bearings at positions predicted one velocity lag ahead
# (p + v (age + lead)): phase lead for the loop, nothing the controllers see changes
# (bearings in, velocity out). Measured against vehicle-sim (final / mean of the last 10 s):
#   lead 0:   eps 0.1 -> 0.55 / 0.55, 0.25 -> 0.11 / 0.13, 0.5 -> 0.14 / 0.22
#   lead 0.1: eps 0.1 -> 0.031 / 0.049 (in memory), 0.03-0.04 / 0.05 over UDP (speed 1 and 3)
#             200 Hz, eps 0.05 -> 0.035 / 0.025 (in memory)
# Rule of thumb with lead: epsilon ~ 5 / rate_hz (CASES.md's 0.1 / 0.05 / 0.02 at 50/100/250 Hz).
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
  epsilon: 0.1                      # sized for 50 Hz (see above), not the paper's 1e-3
  bound: "1 + t/(t+1)"              # Q(t)
  c: 1.2                            # (39) holds with c = 1.2
control:
  rate_hz: 50
  max_speed: 5.0                    # m/s, a drone's realistic limit
  tolerance: 0.15                   # the sampled loop's floor is ~0.1 m at 50 Hz on vehicle-sim
  link_timeout: 1.0
  grace: 5.0
  lead: 0.1                         # s: bearings from positions predicted by the vehicle's velocity lag
simulation:
  nonlinearity: ["t*sin(i*px*pi/8)/(3*(t+1))", "t*cos(i*py*pi/8)/(3*(t+1))"]          # (71)
  fault: ["(t+2)*cos(t+(i-1)*pi/15)/(6*(t+1))", "(t+2)*sin(t+(i-1)*pi/15)/(6*(t+1))"]  # (72)
  delay: 0.0
vehicles:
  base_port: 14540
  sim_base_port: 14580
bus:
  prefix: gcs_bearing/case3-mavlink
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
