"""Reference values from Turanli & Temeltas: region ratios of Table 1 and Table 2."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperTable:
    """Region ratios published for a scenario: agent id -> one value per column."""

    label: str
    columns: tuple[str, ...]
    values: dict[int, tuple[float, ...]]


TABLE1 = PaperTable(
    label="Table 1 (simulation, 15 agents)",
    columns=("paper (Table 1)",),
    values={1: (0.0349,), 2: (0.0560,), 3: (0.0537,), 4: (0.0602,), 5: (0.0669,), 6: (0.0572,),
            7: (0.0527,), 8: (0.0615,), 9: (0.0592,), 10: (0.0661,), 11: (0.0688,),
            12: (0.0614,), 13: (0.0496,), 14: (0.0652,), 15: (0.0629,)},
)
"""Table 1: region ratio per agent at the end of the 15-agent simulation (section 5)."""

TABLE2 = PaperTable(
    label="Table 2 (two Turtlebot 2 robots, three runs, alpha = 3000)",
    columns=("paper run 1 (Table 2)", "paper run 2", "paper run 3"),
    values={1: (0.1950, 0.1917, 0.2120), 2: (0.6484, 0.6534, 0.6342)},
)
"""Table 2. Its columns read "Experiment 1-3"; the text calls them the second, third and fourth
experiments (the first used alpha = 6000). The first column is the headline value."""

_BY_SCENARIO = {"paper-15": TABLE1, "turtlebot-2": TABLE2}


def paper_table(scenario: str) -> PaperTable | None:
    """The paper's region ratios for a bundled scenario name, or None when it has none."""
    return _BY_SCENARIO.get(scenario)
