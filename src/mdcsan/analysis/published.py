"""Published results that ``mdcsan report`` sets beside a Table 1 of our runs, and the paper's
claims about which actor learns better, checked at the runs' budget.

Published numbers are per actor (our actor names) and task family (the MuJoCo task without its
version: ``Hopper`` for ``Hopper-v5``, ``Ant`` for ``AntNoContactForces-v5``), because the sources
used gym v3 and Gymnasium v4 tasks. They are at 1M steps; our runs usually are not, and the report
says at what budget each of ours is.

An ordering claim ``higher above lower`` is checked per task on two statistics of
:func:`mdcsan.analysis.report.make_report`'s rows: Table 1's number (the maximum of the seed-averaged
return, a point estimate) and the final return's IQM with its 95% bootstrap interval. The verdict
says whether the point estimates are in the claimed order and whether the intervals are apart.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..envs import VARIANTS


@dataclass(frozen=True)
class PublishedTable:
    """One published table: ``returns[actor][task family]``, with the source's own names for our
    actors in ``names``; ``setting`` says under what protocol the numbers were made."""

    source: str
    setting: str
    names: Mapping[str, str]
    returns: Mapping[str, Mapping[str, float]]


def _by_task(values: tuple[float, float, float, float]) -> dict[str, float]:
    """Four returns in the papers' task order, Ant / HalfCheetah / Walker2d / Hopper."""
    return dict(zip(("Ant", "HalfCheetah", "Walker2d", "Hopper"), values, strict=True))


#: The MDC-SAN paper's Table 1 (Zhang et al., AAAI 2022): max average return over 10 seeds, 1M steps.
PAPER_TABLE_1 = PublishedTable(
    source="Zhang et al., AAAI 2022, Table 1",
    setting="gym v3 (MuJoCo) tasks, 10 seeds, 1M steps, max of the seed-averaged return",
    names={"dan": "DAN", "pop-dan": "Pop-DAN", "mdc-san": "MDC-SAN"},
    returns={
        "dan": _by_task((4671, 10020, 4139, 3396)),
        "pop-dan": _by_task((5146, 10206, 4361, 3201)),
        "mdc-san": _by_task((5628, 11657, 5566, 3636)),
    },
)

#: An independent re-run (Xu et al., NeurIPS 2025, "Proxy Target"): Gymnasium v4, 5 seeds, 1M steps.
XU_2025 = PublishedTable(
    source="Xu et al., NeurIPS 2025 (Proxy Target)",
    setting="Gymnasium v4 tasks, 5 seeds, 1M steps",
    names={"dan": "TD3, MLP actor", "lif-san": "PopSAN", "mdc-san": "MDC-SAN", "ilc-san": "ILC-SAN"},
    returns={
        "dan": _by_task((4770, 10857, 4340, 3410)),
        "lif-san": _by_task((4590, 9594, 3307, 2772)),
        "mdc-san": _by_task((4800, 9147, 3964, 3446)),
        "ilc-san": _by_task((5584, 9222, 4200, 3403)),
    },
)

#: The tables ``mdcsan report`` sets beside ours, in this order.
PUBLISHED: tuple[PublishedTable, ...] = (PAPER_TABLE_1, XU_2025)


@dataclass(frozen=True)
class Side:
    """Configurations of ``actor`` whose options have the values in ``options`` (the others may be
    anything): one side of an ordering claim, or the configuration a published number is of."""

    actor: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def matches(self, row: Mapping[str, Any]) -> bool:
        """Whether a table row (with ``actor`` and its full ``options``) is of this side."""
        return row["actor"] == self.actor and all(row.get("options", {}).get(k) == v for k, v in self.options.items())


@dataclass(frozen=True)
class Ordering:
    """The claim ``higher`` above ``lower``, and where the paper makes it (``claim``). With
    ``varies`` given, only configurations that differ in those options alone are compared."""

    higher: Side
    lower: Side
    claim: str
    varies: tuple[str, ...] | None = None

    def pairs(self, hi: Mapping[str, Any], lo: Mapping[str, Any]) -> bool:
        """Whether rows ``hi`` and ``lo`` are a pair this claim compares."""
        if not (self.higher.matches(hi) and self.lower.matches(lo)):
            return False
        if self.varies is None:
            return True
        a, b = hi.get("options", {}), lo.get("options", {})
        return all(a.get(k) == b.get(k) for k in set(a) | set(b) if k not in self.varies)


#: Fig. 6's claim, whose two configurations ``mdcsan report`` also plots alone.
FIG6_CLAIM = "Fig. 6, DN above LIF (C_pop)"
#: What that figure compares, its title: the comparison, not the claim's verdict.
FIG6_COMPARISON = "Fig. 6, MDC-SAN (C_pop) with dynamic against LIF neurons"

#: MDC-SAN as the paper trains it: population coding (C_pop) and dynamic neurons with theta*.
MDC_SAN = Side("mdc-san", {"coding": "pop", "neuron": "dn"})

#: The configurations the published actors were, where narrower than any of ours of that actor:
#: both sources' MDC-SAN has C_pop and dynamic neurons, so no ``mdc-san --neuron lif`` is set
#: beside its numbers.
AS_PUBLISHED: Mapping[str, Side] = {"mdc-san": MDC_SAN}

#: The paper's orderings: MDC-SAN above Pop-DAN above DAN (Fig. 3, Table 1; so MDC-SAN above DAN,
#: its headline, checked on its own too; every reading of Pop-DAN's output units is a Pop-DAN); the
#: dynamic neuron above LIF with the coding fixed to C_pop (Fig. 6: the same spiking actor, only its
#: neurons differ); and MDC-SAN above PopSAN's LIF actor (``lif-san``, any coding), a baseline the
#: paper does not show, labelled as such.
PAPER_ORDERINGS: tuple[Ordering, ...] = (
    Ordering(MDC_SAN, Side("pop-dan"), "Fig. 3, Table 1"),
    Ordering(Side("pop-dan"), Side("dan"), "Fig. 3, Table 1"),
    Ordering(MDC_SAN, Side("dan"), "Fig. 3, Table 1"),
    Ordering(MDC_SAN, Side("mdc-san", {"coding": "pop", "neuron": "lif"}), FIG6_CLAIM, varies=("neuron",)),
    Ordering(MDC_SAN, Side("lif-san"), "not in the paper: MDC-SAN above PopSAN's LIF actor"),
)


def task_family(task: str) -> str:
    """``"Hopper-v5"`` -> ``"Hopper"``: the task without its version suffix; a variant mdcsan
    registers (:data:`mdcsan.envs.VARIANTS`) belongs to the family of the task it varies."""
    return re.sub(r"-v\d+$", "", VARIANTS.get(task, task))


def published_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For every table row of ours (``make_report``'s rows) of a configuration as published
    (:data:`AS_PUBLISHED`) whose actor has a published number on its task, the row's numbers beside
    each :data:`PUBLISHED` table's (NaN where that source has none). Keys: ``task``,
    ``configuration``, ``actor``, ``max_avg_return``, ``final_iqm``, ``final_ci_low``,
    ``final_ci_high``, ``final_step_max``, and one per source, its :attr:`PublishedTable.source`."""
    out = []
    for row in rows:
        if not AS_PUBLISHED.get(row["actor"], Side(row["actor"])).matches(row):
            continue
        family = task_family(row["task"])
        published = {t.source: t.returns.get(row["actor"], {}).get(family, math.nan) for t in PUBLISHED}
        if all(math.isnan(v) for v in published.values()):
            continue
        keys = ("task", "configuration", "actor", "max_avg_return", "final_iqm", "final_ci_low", "final_ci_high",
                "final_step_max")
        out.append({**{k: row[k] for k in keys}, **published})
    return out


def ordering_verdict(higher: Mapping[str, Any], lower: Mapping[str, Any]) -> dict[str, str]:
    """Whether ``higher`` is above ``lower`` (two table rows): ``"table_1"`` compares their Table 1
    numbers (``"holds"``, ``"reversed"``, ``"tied"``); ``"final"`` their final-return IQMs and
    intervals (``"holds, intervals apart"``, ``"holds, intervals overlap"``, ``"tied"``,
    ``"reversed, intervals overlap"``, ``"reversed, intervals apart"``). A missing number gives
    ``"no data"``."""
    a, b = higher["max_avg_return"], lower["max_avg_return"]
    if math.isnan(a) or math.isnan(b):
        table_1 = "no data"
    else:
        table_1 = "holds" if a > b else "reversed" if a < b else "tied"
    hi, lo = higher, lower
    if math.isnan(hi["final_iqm"]) or math.isnan(lo["final_iqm"]):
        final = "no data"
    elif hi["final_ci_low"] > lo["final_ci_high"]:
        final = "holds, intervals apart"
    elif hi["final_ci_high"] < lo["final_ci_low"]:
        final = "reversed, intervals apart"
    elif hi["final_iqm"] > lo["final_iqm"]:
        final = "holds, intervals overlap"
    elif hi["final_iqm"] < lo["final_iqm"]:
        final = "reversed, intervals overlap"
    else:
        final = "tied"
    return {"table_1": table_1, "final": final}


def orderings(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every :data:`PAPER_ORDERINGS` claim that ``rows`` (``make_report``'s) can test: per task,
    each pair of configurations the claim compares (:meth:`Ordering.pairs`) that were trained with
    the same conventions (the rows' ``conventions``) and evaluated last at the same step
    (``final_step_max``), so that only the actor differs. Each with :func:`ordering_verdict`'s keys
    and ``task``, ``higher``, ``lower`` (configuration labels), ``claim`` (where the paper makes it)
    and ``rule`` (the index of the claim's :class:`Ordering` in :data:`PAPER_ORDERINGS`)."""
    out = []
    for task in dict.fromkeys(r["task"] for r in rows):
        of_task = [r for r in rows if r["task"] == task]
        for rule, claim in enumerate(PAPER_ORDERINGS):
            for hi in of_task:
                for lo in (r for r in of_task if claim.pairs(hi, r) and _comparable(r, hi)):
                    out.append({"task": task, "higher": hi["configuration"], "lower": lo["configuration"],
                                "claim": claim.claim, "rule": rule, **ordering_verdict(hi, lo)})
    return out


def _comparable(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    return a.get("conventions", "") == b.get("conventions", "") and a["final_step_max"] == b["final_step_max"]
