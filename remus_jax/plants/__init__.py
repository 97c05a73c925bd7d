"""The plants: what the cascade flies.

- `depth_plane`: the paper's depth-plane model, eq. (8), and its exact sampling (`Vehicle`);
- `sixdof`, `trim`, `flying`: Prestero's 6-DOF REMUS, its trim, and the trimmed vehicle the loop flies
  (`FlyingVehicle`, `SixDofPlant`);
- `linear`, `flight_model`, `heave`: continuous linear plants, the 6-DOF vehicle's full linearisation
  at trim and its 4-state heave-and-pitch model;
- `authority`: which vehicles any controller could hold (steady fin, glide envelope);
- `run_plant`: the interface a run asks of its plant (`RunPlant`) and the registry `PLANTS`.

Each plant a loop flies has `loop_plant(scenario, delay)` (`remus_jax.loop.LoopPlant`).
"""
