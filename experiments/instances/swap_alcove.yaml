# Two paper robots swap ends of a one-lane corridor (0.45 m wide; two discs need 0.5 m).
# The only place to pass is a 0.5 x 0.5 m alcove near robot 0's start: robot 0 must duck
# into it and let robot 1 by. A sequential planner that plans robot 0 first sends it
# straight down the corridor, and robot 1 can no longer get out of its way.
environment:
  min: [0.0, 0.0]
  max: [5.0, 1.45]
  obstacles:
    - {type: box, center: [2.5, 0.25], size: [5.0, 0.5]}     # floor of the corridor
    - {type: box, center: [0.5, 1.2], size: [1.0, 0.5]}      # ceiling, left of the alcove
    - {type: box, center: [3.25, 1.2], size: [3.5, 0.5]}     # ceiling, right of the alcove
robots:
  - {type: double_integrator, start: [0.4, 0.725, 0, 0], goal: [4.6, 0.725, 0, 0]}
  - {type: double_integrator, start: [4.6, 0.725, 0, 0], goal: [0.4, 0.725, 0, 0]}
