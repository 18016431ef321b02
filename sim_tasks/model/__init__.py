"""The physical model: scenes, the contact model and time step, metrics, the guard, the
step graph and the simulation that binds it to a device, and the preset scenes."""
