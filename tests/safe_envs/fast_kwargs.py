"""Constructor arguments that keep the generic env tests fast, per env id: the same table the fuzz
command uses (``safe_envs.tools.fuzz.FUZZ_KWARGS``; a new env adds one line there)."""

from safe_envs.tools.fuzz import FUZZ_KWARGS

FAST_KWARGS: dict[str, dict] = FUZZ_KWARGS
