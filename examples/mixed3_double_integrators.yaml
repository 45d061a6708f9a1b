# A mixed team of three robot types, each with its own radius and bounds: the paper's robot, db-CBS's
# double_integrator_0, and a larger, slower type defined here.
environment:
  min: [0.0, 0.0]
  max: [5.0, 5.0]
  obstacles:
    - {type: box, center: [2.5, 1.0], size: [0.4, 2.0]}
    - {type: box, center: [2.5, 4.2], size: [0.4, 1.6]}
parameters:
  large: {robot_radius: 0.2, max_velocity: 0.4, max_acceleration: 1.0}
robots:
  - {type: double_integrator, start: [1.0, 2.6, 0.0, 0.0], goal: [4.0, 2.6, 0.0, 0.0]}
  - {type: double_integrator_0, start: [4.0, 1.5, 0.0, 0.0], goal: [1.0, 3.5, 0.0, 0.0]}
  - {type: large, start: [1.0, 1.2, 0.0, 0.0], goal: [4.0, 3.8, 0.0, 0.0]}
