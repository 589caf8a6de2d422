# Case 3 (CASES.md) made flyable over MAVLink: the same formation, graph, drift
# (71) and faults (72) as configs/case3.yaml, with a boundary layer sized for a
# 50 Hz sampled loop instead of the paper's epsilon = 1e-3.
#
# Why epsilon = 0.25, lead = 0.1 s and integral = 3 at 50 Hz: inside the layer (52) the
# loop gain is 1 + Gamma Q / epsilon per edge. The sampled loop (zero-order hold at
# 1/rate_hz, the vehicle's velocity lag ~0.1 s, its heading turning at <= 6 rad/s, telemetry
# age, 5 m/s limit) chatters when that gain is too big, and a wider layer leaves a steady
# error (drift and faults are rejected only by Gamma Q zeta / epsilon). CASES.md's ZOH + lag
# model gives ||xi|| ~ 0.085 at epsilon 0.1 and `check` accepts epsilon >= 0.0955, but
# vehicle-sim adds model (3)'s attitude loop and telemetry age:
# - control.lead = 0.1 s measures the bearings at positions predicted one velocity lag ahead
#   (p + v (age + lead)): phase lead for the loop; the controllers still see bearings only.
#   Without it epsilon 0.1 .. 0.2 limit-cycles (||xi|| ~ 0.4-0.7, commands at +-5 m/s).
# - With lead, epsilon 0.1 holds 0.03-0.05 on an idle machine, but its commands chatter
#   (0.4 -> 4.6 m/s from one tick to the next at 2-3 cm of error): only just stable. A few
#   late ticks (a busy CPU, --speed 2) push it into a limit cycle of 0.2-0.5 m that the
#   heading-rate limit sustains. 0.125 and 0.15 do it less often, not never (0.15 failed a
#   loaded CI run). At 0.25 the loop is linear: commands change by < 0.01 m/s a tick.
# - control.integral = 3 (the command plus 3/s times its running integral; still bearing-
#   only) takes out the steady error the wider layer leaves.
# Measured, distributed run (vehicle-sim, coordinator, one agent process per follower, real
# time, 30 s) with 3 busy-loop processes beside it on the 2 cores; held = median ||xi||
# over the last 5 s, max = largest after 10 s:
#   eps 0.1,  no integral (4 runs): held 0.05-0.20, max 0.38-0.56, above 0.15 26-70 % of the time
#   eps 0.15, integral 2 (6 runs):  held 0.027 in 5, one burst (held 0.16, max 0.33)
#   eps 0.25, integral 3 (5 runs):  held 0.034, max 0.043-0.044, no burst
#   eps 0.3,  integral 3 (5 runs):  held 0.041, max 0.053-0.054, no burst
# and `gcs-bearing demo ... --speed 2 --until 30`: eps 0.1 reached the tolerance in 1 of 4
# runs; this file in 2 of 2 (final 0.029-0.030).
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
vehicles:
  base_port: 14540
  sim_base_port: 14580
bus:
  prefix: gcs_bearing/case3-mavlink
  zenoh: {mode: peer, listen: ["tcp/127.0.0.1:7447"], connect: []}
