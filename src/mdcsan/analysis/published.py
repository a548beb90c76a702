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
A claim that two configurations perform alike (Fig. 4's third) is checked on the same two
statistics (:func:`alike_verdict`): how far apart the Table 1 numbers are, and whether the final
intervals overlap.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..envs import VARIANTS
from ..neurons import THETA_STAR, neuron_kind


@dataclass(frozen=True)
class PublishedTable:
    """One published table: ``returns[actor][task family]``, with the source's own names for our
    actors in ``names``; ``setting`` says under what protocol the numbers were made, ``algo`` which
    algorithm trained them (``mdcsan train --algo``)."""

    source: str
    setting: str
    names: Mapping[str, str]
    returns: Mapping[str, Mapping[str, float]]
    algo: str = "td3"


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
        """Whether rows ``hi`` and ``lo`` are a pair this claim compares (where ``neuron`` varies,
        the parameters of either neuron kind vary with it)."""
        if not (self.higher.matches(hi) and self.lower.matches(lo)):
            return False
        if self.varies is None:
            return True
        a, b = hi.get("options", {}), lo.get("options", {})
        varies = set(self.varies)
        if "neuron" in varies:
            varies |= neuron_parameters(a.get("neuron")) | neuron_parameters(b.get("neuron"))
        return all(a.get(k) == b.get(k) for k in set(a) | set(b) if k not in varies)


def neuron_parameters(name: str | None) -> set[str]:
    """The parameters the neuron kind ``name`` declares (none for a kind not found here)."""
    try:
        return set(neuron_kind(name).params) if name is not None else set()
    except ValueError:
        return set()


@dataclass(frozen=True)
class Alike:
    """The claim that ``first`` and ``second`` perform alike ("little difference"), and where the
    paper makes it (``claim``); ``varies`` as in :class:`Ordering`."""

    first: Side
    second: Side
    claim: str
    varies: tuple[str, ...] | None = None

    def pairs(self, a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
        """Whether rows ``a`` and ``b`` are a pair this claim compares (as :meth:`Ordering.pairs`)."""
        return Ordering(self.first, self.second, self.claim, self.varies).pairs(a, b)


def mdc_san(coding: str = "pop") -> Side:
    """MDC-SAN as the paper trains it, dynamic neurons with theta*, with the input coding ``coding``."""
    return Side("mdc-san", {"coding": coding, "neuron": "dn", "theta": list(THETA_STAR)})


#: Fig. 6's claim, whose two configurations ``mdcsan report`` also plots alone.
FIG6_CLAIM = "Fig. 6, DN above LIF (C_pop)"
#: What that figure compares, its title: the comparison, not the claim's verdict.
FIG6_COMPARISON = "Fig. 6, MDC-SAN (C_pop) with dynamic against LIF neurons"

#: MDC-SAN as the paper trains it: population coding (C_pop) and dynamic neurons with theta*.
MDC_SAN = mdc_san("pop")

#: Fig. 4's input codings of MDC-SAN (dynamic neurons, theta*): C_pop, C_pop + C_det, C_pop +
#: C_uni, C_pop + C_poi and the rate coding alone, C_poi.
FIG4_CODINGS = ("pop", "pop-det", "pop-uni", "pop-poi", "poi")
#: The population codings followed by a rate coding (spikes at the input): Fig. 4's third claim.
FIG4_RATE_CODINGS = ("pop-det", "pop-uni", "pop-poi")
#: Fig. 4's three claims (Results, "the impact of various input coding methods"): C_poi "far
#: inferior to population coding-based methods", "C_pop achieved the best performance", and "the
#: other three population coding-based methods had little difference in performance".
FIG4_CLAIMS = ("Fig. 4, C_poi below each population coding", "Fig. 4, C_pop above each other coding",
               "Fig. 4, C_pop + rate codings alike")
#: What ``mdcsan report``'s Fig. 4 figure compares, its title.
FIG4_COMPARISON = "Fig. 4, MDC-SAN (DN, theta*) with its input codings"

#: Fig. 5's generalisation claim (the paper's Fig. 6 text: "the dynamic parameters of DNs learned
#: from a task could be generalized to other similar tasks"): MDC-SAN (C_pop) with a theta of
#: ``--dn-theta`` not below the same actor with theta*.
FIG5_CLAIM = "Fig. 5, learned theta not below theta* (C_pop)"

#: The configurations the published actors were, where narrower than any of ours of that actor:
#: both sources' MDC-SAN has C_pop and dynamic neurons with theta*, so no ``mdc-san --neuron lif``
#: nor ``--dn-theta`` cell is set beside its numbers.
AS_PUBLISHED: Mapping[str, Side] = {"mdc-san": MDC_SAN}

#: The paper's orderings: MDC-SAN above Pop-DAN above DAN (Fig. 3, Table 1; so MDC-SAN above DAN,
#: its headline, checked on its own too; every reading of Pop-DAN's output units is a Pop-DAN);
#: Fig. 4's first two claims, C_poi below each of the four population codings and C_pop above each
#: of the other four (only the coding differs); a learned theta not below theta* (Fig. 5, only theta
#: differs); the dynamic neuron above LIF with the coding fixed to C_pop (Fig. 6: the same spiking
#: actor, only its neurons differ); and MDC-SAN above PopSAN's LIF actor (``lif-san``, any coding),
#: a baseline the paper does not show, labelled as such.
PAPER_ORDERINGS: tuple[Ordering, ...] = (
    Ordering(MDC_SAN, Side("pop-dan"), "Fig. 3, Table 1"),
    Ordering(Side("pop-dan"), Side("dan"), "Fig. 3, Table 1"),
    Ordering(MDC_SAN, Side("dan"), "Fig. 3, Table 1"),
    *(Ordering(mdc_san(c), mdc_san("poi"), FIG4_CLAIMS[0], varies=("coding",)) for c in FIG4_CODINGS[:-1]),
    *(Ordering(MDC_SAN, mdc_san(c), FIG4_CLAIMS[1], varies=("coding",)) for c in FIG4_CODINGS[1:]),
    Ordering(Side("mdc-san", {"coding": "pop", "neuron": "dn"}), MDC_SAN, FIG5_CLAIM, varies=("theta",)),
    Ordering(MDC_SAN, Side("mdc-san", {"coding": "pop", "neuron": "lif"}), FIG6_CLAIM, varies=("neuron",)),
    Ordering(MDC_SAN, Side("lif-san"), "not in the paper: MDC-SAN above PopSAN's LIF actor"),
)

#: The paper's claims of configurations alike: Fig. 4's third, the three population codings
#: followed by a rate coding pairwise (only the coding differs).
PAPER_ALIKE: tuple[Alike, ...] = tuple(
    Alike(mdc_san(a), mdc_san(b), FIG4_CLAIMS[2], varies=("coding",))
    for i, a in enumerate(FIG4_RATE_CODINGS) for b in FIG4_RATE_CODINGS[i + 1:])


def task_family(task: str) -> str:
    """``"Hopper-v5"`` -> ``"Hopper"``: the task without its version suffix; a variant mdcsan
    registers (:data:`mdcsan.envs.VARIANTS`) belongs to the family of the task it varies."""
    return re.sub(r"-v\d+$", "", VARIANTS.get(task, task))


def published_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For every table row of ours (``make_report``'s rows) of a configuration as published
    (:data:`AS_PUBLISHED`) whose actor has a published number on its task (the family of its
    Gymnasium id ``env``, whatever keyword arguments made it), the row's numbers beside each
    :data:`PUBLISHED` table's (NaN where that source has none, or trained with another algorithm
    than the row's ``algo``). Keys: ``task``,
    ``configuration``, ``actor``, ``max_avg_return``, ``final_iqm``, ``final_ci_low``,
    ``final_ci_high``, ``final_step_max``, and one per source, its :attr:`PublishedTable.source`."""
    out = []
    for row in rows:
        if not AS_PUBLISHED.get(row["actor"], Side(row["actor"])).matches(row):
            continue
        family = task_family(row["env"])
        published = {t.source: t.returns.get(row["actor"], {}).get(family, math.nan)
                     if t.algo == row["algo"] else math.nan for t in PUBLISHED}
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


def alike_verdict(first: Mapping[str, Any], second: Mapping[str, Any]) -> dict[str, str]:
    """Whether two table rows perform alike: ``"table_1"`` says how far apart their Table 1 numbers
    are, as a share of the larger in magnitude (``"3.1% apart"``: a point estimate, with no interval
    to tell little from much); ``"final"`` reads their final-return intervals: ``"holds, intervals
    overlap"`` (no difference found) or ``"does not hold, intervals apart"``. A missing number gives
    ``"no data"``."""
    a, b = first["max_avg_return"], second["max_avg_return"]
    if math.isnan(a) or math.isnan(b):
        table_1 = "no data"
    else:
        scale = max(abs(a), abs(b))
        table_1 = f"{abs(a - b) / scale if scale else 0.0:.1%} apart"
    if math.isnan(first["final_iqm"]) or math.isnan(second["final_iqm"]):
        final = "no data"
    elif first["final_ci_low"] > second["final_ci_high"] or first["final_ci_high"] < second["final_ci_low"]:
        final = "does not hold, intervals apart"
    else:
        final = "holds, intervals overlap"
    return {"table_1": table_1, "final": final}


def orderings(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every :data:`PAPER_ORDERINGS` claim that ``rows`` (``make_report``'s) can test: per task,
    each pair of configurations the claim compares (:meth:`Ordering.pairs`) that were trained with
    the same conventions (the rows' ``conventions``) and evaluated last at the same step
    (``final_step_max``), so that only the actor differs. Each with :func:`ordering_verdict`'s keys
    and ``task``, ``higher``, ``lower`` (configuration labels), ``claim`` (where the paper makes it)
    and ``rule`` (the index of the claim's :class:`Ordering` in :data:`PAPER_ORDERINGS`)."""
    return [{"task": task, "higher": a["configuration"], "lower": b["configuration"], "claim": claim.claim,
             "rule": rule, **ordering_verdict(a, b)} for task, rule, claim, a, b in _pairs(rows, PAPER_ORDERINGS)]


def alike(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every :data:`PAPER_ALIKE` claim that ``rows`` can test, on the pairs :func:`orderings` would
    compare: each with :func:`alike_verdict`'s keys and ``task``, ``first``, ``second``
    (configuration labels) and ``claim``."""
    return [{"task": task, "first": a["configuration"], "second": b["configuration"], "claim": claim.claim,
             **alike_verdict(a, b)} for task, _, claim, a, b in _pairs(rows, PAPER_ALIKE)]


def _pairs(rows: list[dict[str, Any]], claims: Sequence[Ordering | Alike]) -> list[tuple[Any, ...]]:
    """``(task, index of the claim, claim, row, row)`` for each claim's pairs of two distinct
    comparable rows of a task: tasks in the rows' order, then claims, then rows."""
    out = []
    for task in dict.fromkeys(r["task"] for r in rows):
        of_task = [r for r in rows if r["task"] == task]
        for rule, claim in enumerate(claims):
            for a in of_task:
                out += [(task, rule, claim, a, b) for b in of_task
                        if b is not a and claim.pairs(a, b) and _comparable(a, b)]
    return out


def _comparable(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    return a.get("conventions", "") == b.get("conventions", "") and a["final_step_max"] == b["final_step_max"]
