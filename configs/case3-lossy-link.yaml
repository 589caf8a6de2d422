# Case 3 (CASES.md) for a lossy, delayed link: the same formation, graph, drift (71),
# faults (72), law (51), Gamma and tolerance (0.15 m) as configs/case3-mavlink.yaml, tuned
# for links like issue 6's 20 % loss, 50 ms latency and 20 ms jitter each way.
#
# With ~120 ms of round trip on top of the vehicle's 0.1 s velocity lag, case3-mavlink's
# tuning (epsilon 0.1, lead 0.1 s at the time; 0.25 with integral 3 now does too) settles near 1 m: it steers from where the vehicles were
# 60 ms ago, and its command acts 60 ms late. Widening the layer alone does not fix that
# (epsilon 0.3 or 0.5 without prediction: ~0.9-1.1 m). Three mission fields do
# (README "Link latency"):
#   latency: auto    each follower's position is predicted across the link's one-way
#                    latency (half its TIMESYNC round trip) by replaying the commands
#                    already sent through a velocity lag of `velocity_lag` (a Smith predictor)
#   epsilon 0.3, lead 0.04 s: the layer and the lead the predicted loop tolerates
#   integral: 3      k_I: the command plus k_I times its running integral (bearing-only:
#                    an integral of the law's own output), taking out the steady error
#                    the wider layer leaves against (71)/(72)
# Measured in memory (tests/_memfly.py, faults and drift on, 20 s; mean / max of the last 5 s):
#   20 % loss, 50 ms + 20 ms jitter:  case3-mavlink 0.95 / 2.3;  prediction only (eps 0.3,
#                                     lead 0.04) 0.17 / 0.25;  this file 0.078 / 0.10
#                                     (seeds 1-3: 0.083-0.087); latency 30 ms: 0.061
#   a clean link:                     this file 0.033 / 0.055 (case3-mavlink with eps 0.1, no integral: 0.057 / 0.08)
# The predictor needs the latency right to ~20 ms: declaring 40 or 80 ms on this link
# instead of measuring it leaves 0.36-0.45 m.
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
vehicles:
  base_port: 14540
  sim_base_port: 14580
bus:
  prefix: gcs_bearing/case3-lossy-link
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
