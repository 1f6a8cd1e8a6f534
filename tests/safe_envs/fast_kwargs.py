"""Constructor arguments that keep the generic env tests fast, per env id (one line each)."""

FAST_KWARGS: dict[str, dict] = {
    "safe_envs/ACC-v0": {},
    "safe_envs/TractorTrailerTurn-v0": {},
    "safe_envs/TractorTrailerClutter-v0": {},
    "safe_envs/TractorTrailerCourse-v0": {"n_obstacles": 4},
    "safe_envs/ActiveSuspension-v0": {"duration_s": 0.5},
    "safe_envs/ACCSwitching-v0": {"duration_s": 2.0},
    "safe_envs/ACCHighway-v0": {"duration_s": 3.0, "vehicles_count": 10, "lanes_count": 2},
    "safe_envs/QuadrotorVIO-v0": {"duration_s": 4.0},
}
