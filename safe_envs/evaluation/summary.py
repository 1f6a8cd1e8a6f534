"""Episode rows → summary rows, and the one text-table printer of every command and script.

:func:`summarise` aggregates the per-episode safety statistics (``shields.RecordSafetyStatistics``,
``docs/shields.md``) of a group of episodes; :func:`summary_rows` groups rows and summarises each
group. :func:`format_table` prints rows in one of three layouts:

* ``"fixed"`` — columns of fixed width, each value formatted by its own format string
  (``safe-envs-evaluate``, ``safe-envs-bench``);
* ``"markdown"`` — a GitHub table (the reproduction scripts);
* ``"grid"`` — columns as wide as their widest cell, ``" | "`` between them, ``-+-`` under the header.

Example:
    >>> rows = [{"policy": "max", "viol": 0.5}, {"policy": "nominal", "viol": 0.0}]
    >>> print(format_table(rows, [Column("policy"), Column("viol", fmt="{:.2f}")], style="markdown"))
    | policy | viol |
    |---|---|
    | max | 0.50 |
    | nominal | 0.00 |
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_envs.evaluation.stats import DEFAULT_CONFIDENCE, check_confidence, upper_bound

__all__ = [
    "ANY_POLICY_COLUMNS",
    "EVALUATE_COLUMNS",
    "Column",
    "format_table",
    "general",
    "summarise",
    "summary_rows",
]

STYLES = ("fixed", "markdown", "grid")


def summarise(rows: Sequence[Mapping[str, Any]], confidence: float = DEFAULT_CONFIDENCE) -> dict[str, Any]:
    """Aggregate per-episode statistics into one summary row.

    Counts over episodes: ``episodes``, ``violating_episodes`` (episodes with any true ``h < 0``),
    ``collision_episodes`` (episodes with ``info["collision"]``) and, where the rows carry the key
    (``info["deadlock"]``, e.g. a vehicle stuck in front of an obstacle), ``deadlock_episodes``;
    a summary of rows without the key has no ``deadlock_episodes`` (a blank cell, not a zero).

    Totals: ``steps``, ``violation_steps``, ``relaxed_steps`` (shield steps whose QP needed a slack:
    the barrier conditions could not all hold within the input bounds) and ``infeasible_steps``;
    ``relaxed_fraction`` is ``relaxed_steps / steps`` (of all steps, shielded or not).

    ``distinct_episodes``: the number of different episodes among ``rows``, two episodes counting as
    the same when their return, length, minimum ``h``, violation and relaxed steps and mean correction
    are bit-for-bit equal. A fixed scene under a deterministic policy repeats one episode for every
    seed: ``episodes`` seeds are then ``distinct_episodes = 1`` sample, and a rate over them is one
    outcome, not a frequency.

    Confidence bounds (:mod:`safe_envs.evaluation.stats`): ``violation_ub`` and ``collision_ub``, the
    one-sided Clopper–Pearson upper bounds at ``confidence`` (stored as ``confidence``) on the
    per-episode probability of a violating and of a collision episode, from the counts above
    (``1 − α^{1/n}`` ≈ ``3/n`` at 95 % when there are none: "0 of n" reads as "≤ 3/n").

    Means over episodes: ``violation_rate``, ``collision_rate``, ``intervention_rate``,
    ``mean_correction``, ``success_rate``, ``return``, ``length`` and ``shield_us`` (mean QP solve
    time per shielded step, µs); ``min_h`` is the minimum and ``max_penetration`` the maximum over
    episodes. Empty ``rows`` raise :class:`ValueError`.
    """
    if not rows:
        raise ValueError("rows must hold at least one episode")
    confidence = check_confidence(confidence)

    def mean(key: str) -> float:
        return float(np.mean([float(r[key]) for r in rows]))

    def total(key: str) -> int:
        return int(np.sum([r[key] for r in rows]))

    steps = total("l")
    keys = ("r", "l", "min_h", "violation_steps", "relaxed_steps", "mean_correction")
    out: dict[str, Any] = {
        "episodes": len(rows),
        "distinct_episodes": len({tuple(float(r[k]).hex() for k in keys) for r in rows}),  # NaN == NaN
        "violating_episodes": total("violated"),
        "violation_steps": total("violation_steps"),
        "collision_episodes": total("collision"),
        "confidence": confidence,
        "violation_ub": upper_bound(total("violated"), len(rows), confidence),
        "collision_ub": upper_bound(total("collision"), len(rows), confidence),
        "violation_rate": mean("violated"),
        "collision_rate": mean("collision"),
        "min_h": float(np.min([r["min_h"] for r in rows])),
        "max_penetration": float(np.max([r["max_penetration"] for r in rows])),
        "intervention_rate": mean("intervention_rate"),
        "mean_correction": mean("mean_correction"),
        "steps": steps,
        "relaxed_steps": total("relaxed_steps"),
        "relaxed_fraction": total("relaxed_steps") / steps if steps else math.nan,
        "infeasible_steps": total("infeasible_steps"),
        "success_rate": mean("success"),
        "return": mean("r"),
        "length": mean("l"),
        "shield_us": 1e6 * mean("mean_solve_time_s"),
    }
    flagged = [r["deadlock"] for r in rows if "deadlock" in r]
    if flagged:
        out["deadlock_episodes"] = int(np.sum(flagged))
    return out


def summary_rows(
    rows: Sequence[Mapping[str, Any]],
    keys: Sequence[str] = ("env", "policy", "shield"),
    confidence: float = DEFAULT_CONFIDENCE,
) -> list[dict[str, Any]]:
    """One :func:`summarise` row (bounds at ``confidence``) per distinct value of ``keys``, in order of
    first appearance."""
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    return [{**dict(zip(keys, g, strict=True)), **summarise(sel, confidence)} for g, sel in groups.items()]


def general(digits: int) -> Callable[[Any], str]:
    """Cell formatter: floats with ``digits`` significant digits (``{:.Ng}``), anything else ``str``."""

    def fmt(value: Any) -> str:
        return f"{value:.{digits}g}" if isinstance(value, float) else str(value)

    return fmt


@dataclass(frozen=True)
class Column:
    """One column of :func:`format_table`.

    Attributes:
        key: the row key.
        header: the column title (default: ``key``).
        fmt: a format string, called as ``fmt.format(value, row=row)`` (so ``{row[other_key]}``
            may show a second value), or a callable ``value -> str``.
        missing: the cell of a row without ``key``.
        width, align: header width and alignment (``"<"``, ``">"``) in the ``"fixed"`` style; by
            default read from ``fmt``'s first field (``"{:>8.3g}"`` → ``">"``, 8).
    """

    key: str
    header: str | None = None
    fmt: str | Callable[[Any], str] = "{}"
    missing: str = "-"
    width: int | None = None
    align: str | None = None

    @property
    def title(self) -> str:
        return self.key if self.header is None else self.header

    def cell(self, row: Mapping[str, Any]) -> str:
        if self.key not in row:
            return self.missing
        value = row[self.key]
        return self.fmt(value) if callable(self.fmt) else self.fmt.format(value, row=row)

    def fixed_header(self) -> str:
        match = re.match(r"[^{]*\{:([<>^]?)(\d*)", self.fmt) if isinstance(self.fmt, str) else None
        align = self.align or (match.group(1) if match else "") or "<"
        width = self.width if self.width is not None else int(match.group(2) or 0) if match else 0
        return self.title.rjust(width) if align == ">" else self.title.ljust(width)


def format_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[Column],
    style: str = "fixed",
    header: bool = True,
    indent: str = "",
) -> str:
    """Rows as a text table (see the module docstring for the styles); ``header=False`` omits titles."""
    if style not in STYLES:
        raise ValueError(f"style must be one of {STYLES}, got {style!r}")
    cells = [[c.cell(r) for c in columns] for r in rows]
    if style == "fixed":
        head = [" ".join(c.fixed_header() for c in columns)]
        body = [" ".join(row) for row in cells]
    elif style == "markdown":
        head = ["| " + " | ".join(c.title for c in columns) + " |", "|" + "---|" * len(columns)]
        body = ["| " + " | ".join(row) + " |" for row in cells]
    else:
        widths = [max(len(c.title), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
        head = [
            " | ".join(c.title.ljust(w) for c, w in zip(columns, widths, strict=True)),
            "-+-".join("-" * w for w in widths),
        ]
        body = [" | ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    lines = (head if header else []) + body
    return "\n".join(indent + line for line in lines)


EVALUATE_COLUMNS: tuple[Column, ...] = (
    Column("env", "env", "{:<34}"),
    Column("policy", "policy", "{:<9}"),  # "adversary"
    Column("shield", "shield", "{:<6}"),
    Column("episodes", "n", "{:>4}"),
    Column("distinct_episodes", "dist", "{:>4}"),
    Column("violation_rate", "viol", "{:>6.2f}"),
    Column("violation_ub", "viol≤", "{:>6.3f}"),
    Column("collision_rate", "coll", "{:>6.2f}"),
    Column("collision_ub", "coll≤", "{:>6.3f}"),
    Column("min_h", "min h", "{:>9.3g}"),
    Column("max_penetration", "max pen", "{:>8.3g}"),
    Column("intervention_rate", "interv", "{:>6.2f}"),
    Column("mean_correction", "mean |du|", "{:>8.3g}"),
    Column("relaxed_steps", "relax", "{:>5}"),
    Column("relaxed_fraction", "relax%", "{:>6.1%}"),
    Column("infeasible_steps", "infea", "{:>5}"),
    Column("success_rate", "succ", "{:>6.2f}"),
    Column("return", "return", "{:>9.3g}"),
    Column("shield_us", "µs/step", "{:>7.1f}"),
)
"""The columns of the ``safe-envs-evaluate`` table (a :func:`summarise` row plus env/policy/shield;
``dist``: the distinct episodes among the ``n``, see :func:`summarise`; ``viol≤``, ``coll≤``: the
upper confidence bounds ``violation_ub``, ``collision_ub`` on the per-episode probabilities)."""

ANY_POLICY_COLUMNS: tuple[Column, ...] = (
    Column("env", "env"),
    Column("policy", "policy"),
    Column("shield", "shield"),
    Column("episodes", "episodes"),
    Column("distinct_episodes", "distinct"),
    Column("violating_episodes", "violating episodes"),
    Column("violation_ub", "p(violation) ≤", general(3)),
    Column("violation_steps", "violation steps"),
    Column("collision_episodes", "collisions"),
    Column("collision_ub", "p(collision) ≤", general(3)),
    Column("max_penetration", "max penetration", general(3)),
    Column("relaxed_fraction", "relaxed %", "{:.1%}"),
    Column("intervention_rate", "intervention", "{:.2f}"),
    Column("success_rate", "success", "{:.2f}"),
    Column("deadlock_episodes", "deadlocks", missing=""),
)
"""The Markdown table of the any-policy evaluation (``scripts/reproduce_any_policy.py``): a
:func:`summarise` row plus env/policy/shield; ``distinct`` counts the different episodes among them
(one for a fixed scene under a deterministic policy), ``collisions`` and ``deadlocks`` count
episodes, the deadlock cell is blank where the env reports no ``info["deadlock"]``;
``p(violation) ≤`` and ``p(collision) ≤`` are the one-sided upper confidence bounds on the per-episode
probabilities (``violation_ub``, ``collision_ub`` at the row's ``confidence``, 95 % by default)."""
