# Two paper robots in a one-lane corridor (0.45 m wide; two discs need 0.5 m) with one
# 0.5 x 0.5 m alcove. Robot 0 only has to shift 0.7 m to the right, but robot 1 must get
# from the right end to the left end, past robot 0. The joint-space planner finds the
# alcove solution: robot 0 backs into the alcove, lets robot 1 by, then goes to its goal.
# A sequential planner plans robot 0 alone first: it drives straight to its goal and parks
# there, and robot 1, which can never pass it in the corridor, is trapped.
environment:
  min: [0.0, 0.0]
  max: [3.4, 1.45]
  obstacles:
    - {type: box, center: [1.7, 0.25], size: [3.4, 0.5]}     # floor of the corridor
    - {type: box, center: [0.5, 1.2], size: [1.0, 0.5]}      # ceiling, left of the alcove
    - {type: box, center: [2.45, 1.2], size: [1.9, 0.5]}     # ceiling, right of the alcove
robots:
  - {type: double_integrator, start: [1.9, 0.725, 0, 0], goal: [2.6, 0.725, 0, 0]}
  - {type: double_integrator, start: [3.0, 0.725, 0, 0], goal: [0.4, 0.725, 0, 0]}
