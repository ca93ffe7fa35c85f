"""The simulated vehicle: the seed's quadrotor model, its actuators, disturbances and ground."""
