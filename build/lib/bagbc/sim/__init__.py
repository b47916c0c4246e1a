"""Everything that touches the simulator: making envs, the task specs, rendering point clouds."""
