"""Constructor arguments that keep the generic env tests fast, per env id (one line each)."""

FAST_KWARGS: dict[str, dict] = {
    "safe_envs/ACC-v0": {},
}
