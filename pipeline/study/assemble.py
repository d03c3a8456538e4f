"""A validated :class:`~pipeline.study.schema.Study` from a parsed TOML document: the top-level
keys, techniques, ``[sweep]`` and its axes, ``[rate]``, ``[verify]``, ``[deployments]``, and
the checks of every point of the sweep."""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import fields
from typing import Any

from pipeline.study.figures import REGISTRY as FIGURES
from pipeline.study.schema import (
    REFINEMENT_KEYS,
    VERIFY_MODELS,
    ConfigError,
    Deployments,
    RateCurve,
    Reliability,
    Scenario,
    SolverOptions,
    Study,
    VerifySettings,
    show_value,
)
from pipeline.study.values import (
    CHOICES,
    as_float,
    bad_value,
    cause_finder,
    check_chi_count,
    check_no_fly,
    check_number,
    closest_keys,
    coerce_table,
    validate_scenario,
)

_TOP = {
    "title",
    "figure",
    "kind",
    "techniques",
    "sweep",
    "scenario",
    "solver",
    "rate",
    "verify",
    "deployments",
    "reliability",
}


def verify_from_dict(src: str, table: dict, base: VerifySettings | None = None) -> VerifySettings:
    """A validated :class:`VerifySettings` from a ``[verify]`` table (or the command line's
    settings, ``src`` naming where they came from); ``los``/``blockage`` take one model name
    or a list of them."""
    from pipeline.study.limits import (
        BLOCKAGE_CELL_MIN_M,
        MAX_FLIGHTS,
    )  # local: the study checks stay import-light

    table = dict(table)
    models = {}
    for key, allowed in VERIFY_MODELS.items():
        if key in table:
            v = table.pop(key)
            vals = [v] if isinstance(v, str) else v
            if (
                not isinstance(vals, list)
                or not vals
                or not all(isinstance(x, str) and x in allowed for x in vals)
                or len(set(vals)) != len(vals)
            ):
                raise bad_value(
                    src,
                    f"verify.{key}",
                    v,
                    f"one of {', '.join(allowed)}, or a list of distinct ones",
                )
            models[key] = tuple(vals)
    out = coerce_table(src, "verify", VerifySettings, table, base or VerifySettings())
    if out.flights < 2 or out.flights > MAX_FLIGHTS:
        raise bad_value(
            src,
            "verify.flights",
            out.flights,
            f"an integer from 2 to {MAX_FLIGHTS:,} (a standard error needs two flights)",
        )
    if not out.blockage_cell_m >= BLOCKAGE_CELL_MIN_M:
        raise bad_value(
            src,
            "verify.blockage_cell_m",
            out.blockage_cell_m,
            f"a value >= {BLOCKAGE_CELL_MIN_M:g} [m]",
        )
    return dataclasses.replace(out, **models)


def reliability_from_dict(src: str, table: dict) -> Reliability:
    """A validated :class:`Reliability` from a ``[reliability]`` table."""
    from pipeline.study.limits import BLOCKAGE_CELL_MIN_M, MAX_FLIGHTS, MAX_RELIABILITY_STEPS
    from pipeline.study.reliability import TAIL_FLIGHTS_MIN, aim_level

    table = dict(table)
    for key, allowed in VERIFY_MODELS.items():
        if key in table and (not isinstance(table[key], str) or table[key] not in allowed):
            raise bad_value(
                src, f"reliability.{key}", table[key], f"one of {', '.join(allowed)} (one model)"
            )
    out = coerce_table(src, "reliability", Reliability, table, Reliability())
    if not 0.0 < out.target < 1.0:
        raise bad_value(src, "reliability.target", out.target, "a probability in (0, 1)")
    if out.flights < 2 or out.flights > MAX_FLIGHTS:
        raise bad_value(
            src, "reliability.flights", out.flights, f"an integer from 2 to {MAX_FLIGHTS:,}"
        )

    def tail(F: int) -> float:  # flights below the quantile the search aims at
        return (1.0 - aim_level(out.target, F)) * F

    if not tail(out.flights) >= TAIL_FLIGHTS_MIN:
        lo, hi = out.flights, MAX_FLIGHTS  # tail(F) grows with F: the least F that is enough
        if tail(hi) >= TAIL_FLIGHTS_MIN:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (lo, mid) if tail(mid) >= TAIL_FLIGHTS_MIN else (mid, hi)
            enough = f"at least {hi:,}"
        else:
            enough = f"more than the limit of {MAX_FLIGHTS:,}: lower reliability.target"
        raise ConfigError(
            f"{src}: reliability.target = {out.target:g} with reliability.flights = "
            f"{out.flights:,} leaves fewer than {TAIL_FLIGHTS_MIN} flights below the "
            f"quantile the search aims at; reliability.flights must be {enough}"
        )
    if not out.blockage_cell_m >= BLOCKAGE_CELL_MIN_M:
        raise bad_value(
            src,
            "reliability.blockage_cell_m",
            out.blockage_cell_m,
            f"a value >= {BLOCKAGE_CELL_MIN_M:g} [m]",
        )
    if out.check_seed == out.seed:
        raise bad_value(
            src,
            "reliability.check_seed",
            out.check_seed,
            f"a seed other than reliability.seed = {out.seed} (the final check flies fresh "
            f"flights, not the search's)",
        )
    if out.max_steps > MAX_RELIABILITY_STEPS:
        raise bad_value(
            src,
            "reliability.max_steps",
            out.max_steps,
            f"an integer from 1 to {MAX_RELIABILITY_STEPS} (README, Limits)",
        )
    return out


def _check_reliability_study(src: str, study: Study) -> None:
    """``[reliability]`` searches the margins of an SCA study's cases: it needs kind =
    'sca', and sets solver.chi_mbit itself (a swept chi_mbit would start the same search
    again at each value)."""
    if study.kind != "sca":
        raise ConfigError(
            f"{src}: [reliability] searches the cases of a kind = 'sca' study; this one has "
            f"kind = {study.kind!r}"
        )
    if any(k == "solver.chi_mbit" for k, _ in study.axes):
        raise ConfigError(
            f"{src}: sweep.solver.chi_mbit: [reliability] finds the margins itself; set "
            f"[solver] chi_mbit for the search's first step, or remove [reliability]"
        )


def _check_figure(src: str, figure: str, kind: str) -> None:
    if not figure:
        return
    if figure not in FIGURES:
        near = difflib.get_close_matches(figure, list(FIGURES), n=1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        raise ConfigError(
            f"{src}: figure = {figure!r} is not a figure the report draws{hint}; "
            f"allowed: {', '.join(FIGURES)}, or none (leave it out)"
        )
    if FIGURES[figure].kind != kind:
        raise ConfigError(
            f"{src}: figure = {figure!r} is drawn from a kind = "
            f"{FIGURES[figure].kind!r} study, but this study has kind = {kind!r}"
        )


#: a study's name is its folder under --out: letters, digits, '_', '.', '-', and not '.' or '..'
_STUDY_NAME = re.compile(r"[A-Za-z0-9_.-]+")


#: names under ``--out`` that are not study folders: the figures folder and the report's files
#: (the claim locks live in ``.claims``, excluded with every name starting with a dot)
RESERVED_NAMES = ("figures", "report.md", "energy_table.md", "energy_table.csv")


def check_study_name(name: str, src: str) -> None:
    """A study name (the file stem) that is a safe folder name under ``--out``, else
    :class:`ConfigError`."""
    if not _STUDY_NAME.fullmatch(name) or name.startswith("."):
        raise ConfigError(
            f"{src}: study name {name!r} (the file name without .toml) is not "
            f"allowed; expected letters, digits, '_', '.' or '-', not starting "
            f"with '.' (hidden folders such as .claims are the pipeline's)"
        )
    if name in RESERVED_NAMES:
        raise ConfigError(
            f"{src}: study name {name!r} is reserved: <out>/{name} holds the "
            f"pipeline's own output ({', '.join(RESERVED_NAMES)})"
        )


def study_from_dict(doc: dict, name: str, src: str) -> Study:
    """Build a validated :class:`Study` from a parsed TOML document."""
    from pipeline.study.techniques import NAMES as TECHNIQUES

    check_study_name(name, src)
    for key in doc:
        if key not in _TOP:
            near = closest_keys(key, sorted(_TOP))
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key {key!r}{hint}")
    kw: dict[str, Any] = {"name": name, "source": src}
    for key in ("title", "figure", "kind"):
        if key in doc:
            if not isinstance(doc[key], str):
                raise bad_value(src, key, doc[key], "a string")
            if key in CHOICES and doc[key] not in CHOICES[key]:
                raise bad_value(src, key, doc[key], "one of " + ", ".join(CHOICES[key]))
            kw[key] = doc[key]
    for section in ("scenario", "solver", "rate", "sweep", "verify", "deployments", "reliability"):
        if section in doc and not isinstance(doc[section], dict):
            raise bad_value(src, section, doc[section], f"a [{section}] table")
    techniques = doc.get("techniques", [])
    if not isinstance(techniques, list) or not all(isinstance(t, str) for t in techniques):
        raise bad_value(src, "techniques", techniques, "a list of technique names")
    for t in techniques:
        if t not in TECHNIQUES:
            near = difflib.get_close_matches(t, TECHNIQUES, n=1)
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise ConfigError(
                f"{src}: techniques: unknown technique {t!r}{hint}; "
                f"allowed: {', '.join(TECHNIQUES)}"
            )
    if len(set(techniques)) != len(techniques):  # a repeat would be the same cases again
        t = next(t for i, t in enumerate(techniques) if t in techniques[:i])
        raise ConfigError(f"{src}: techniques: {t!r} is given twice")
    kw["techniques"] = tuple(techniques)
    sweep = doc.get("sweep", {})
    Q = sweep.get("Q_mbit", [])
    if not isinstance(Q, list):
        Q = [Q]
    kw["Q_mbit"] = tuple(
        float(check_number(src, f"sweep.Q_mbit[{i}]", v, False)) for i, v in enumerate(Q)
    )
    if any(q <= 0 for q in kw["Q_mbit"]):
        raise bad_value(src, "sweep.Q_mbit", Q, "data constraints > 0 Mbit")
    seen: set = set()
    for i, q in enumerate(kw["Q_mbit"]):  # as for every axis: a repeat is the same case again
        if q in seen:
            raise bad_value(src, f"sweep.Q_mbit[{i}]", Q[i], "values that do not repeat")
        seen.add(q)
    kw["scenario"] = coerce_table(src, "scenario", Scenario, doc.get("scenario", {}), Scenario())
    kw["solver"] = coerce_table(
        src, "solver", SolverOptions, doc.get("solver", {}), SolverOptions()
    )
    kw["axes"] = _sweep_axes(
        src, sweep, doc, kw["scenario"], kw["solver"], (len(kw["techniques"]), len(kw["Q_mbit"]))
    )
    rate = coerce_table(src, "rate", RateCurve, doc.get("rate", {}), RateCurve())
    if rate.x_max <= rate.x_min:
        raise bad_value(src, "rate.x_max", rate.x_max, f"a value > rate.x_min = {rate.x_min}")
    for key in ("points", "draws"):  # a curve needs two points, a standard error two draws
        if getattr(rate, key) < 2:
            raise bad_value(src, f"rate.{key}", getattr(rate, key), "an integer >= 2")
    kw["rate"] = rate
    kw["verify"] = verify_from_dict(src, doc.get("verify", {}))
    kw["deployments"] = _deployments(src, doc, kw.get("kind", "sca"))
    if "reliability" in doc:
        kw["reliability"] = reliability_from_dict(src, doc["reliability"])
    study = Study(**kw)
    if study.reliability is not None:
        _check_reliability_study(src, study)
    _check_figure(src, study.figure, study.kind)
    if study.kind in ("sca", "deployments") and (not study.techniques or not study.Q_mbit):
        raise ConfigError(f"{src}: an SCA study needs 'techniques' and '[sweep] Q_mbit'")
    if study.axes and study.kind != "sca":
        raise ConfigError(
            f"{src}: sweep.{study.axes[0][0]}: only a kind = 'sca' study sweeps "
            f"keys other than Q_mbit (this one has kind = {study.kind!r})"
        )
    if study.kind == "deployments":
        _check_deployment_study(src, study)
        # every check of an SCA study's solver applies to each deployment (q_0, q_F and
        # Delta_max are the [scenario]'s, shared by all of them)
        check_no_fly(src, study)
        return study
    from pipeline.study.limits import cases_problem  # local: the study checks stay import-light

    too_many = cases_problem(
        src, len(study.techniques), len(study.Q_mbit), [(k, len(v)) for k, v in study.axes]
    )
    if too_many is not None:
        raise ConfigError(too_many)
    for axes, sc, opt in study.grid():  # every point of the sweep is checked like a study
        point = dataclasses.replace(study, scenario=sc, solver=opt, axes=())
        _check_sweep_point(point, axes)
    _check_refinement_axes(src, study)
    if study.kind == "rate":
        from pipeline.study.physics import rate_curve_problem

        problem = rate_curve_problem(study.scenario, study.rate)
        if problem is not None:
            raise ConfigError(f"{src}: {problem}")
    if study.kind == "map":  # a figure of the scenario itself (Fig. 1): nothing to solve
        extra = [k for k in ("techniques", "sweep", "rate", "solver", "verify") if k in doc]
        if extra:
            raise ConfigError(
                f"{src}: kind = 'map' has no cases; remove "
                + ", ".join(f"'{k}'" for k in extra)
                + " (a map study takes "
                "title, figure and [scenario] only)"
            )
    return study


def _check_sweep_point(study: Study, axes: tuple) -> None:
    """The size limits and physics checks of one point of a study's sweep (``axes``: its
    ``((key, value), ...)``, empty without axes); a problem names the swept key(s) that
    cause it (raises :class:`ConfigError`)."""
    from pipeline.study.limits import study_size_problem

    src = study.source or study.name
    where = (
        ""
        if not axes
        else (" (at " + ", ".join(f"sweep.{k} = {show_value(v)}" for k, v in axes) + ")")
    )
    try:
        check_chi_count(src, study.solver.chi_mbit, study.scenario.K, " (scenario.q_U)")
        # the size first: it bounds K and W, which the physics checks loop over
        too_big = study_size_problem(study, cause_finder(study.scenario, study.solver))
        if too_big is not None:
            raise ConfigError(too_big)
        validate_scenario(src, study.scenario)
        check_no_fly(src, study)
        if "matching" in study.techniques and study.scenario.W == 0:
            raise ConfigError(
                f"{src}: techniques: 'matching' needs at least one IRS, but "
                f"scenario.q_I is empty (use 'no_irs' for the benchmark without "
                f"IRSs)"
            )
    except ConfigError as e:
        if not where:
            raise
        raise ConfigError(f"{e}{where}") from None


def _check_refinement_axes(src: str, study: Study) -> None:
    """A swept key that only the "converged" discretization reads, in a study none of whose
    points has it, would give one case per value, all the same (one id, one result):
    :class:`ConfigError` naming the key instead of silently running one case."""
    if any(opt.discretization != "paper" for _, _, opt in study.grid()):
        return
    for key, _ in study.axes:
        if key.split(".", 1)[1] in REFINEMENT_KEYS[1:]:  # the keys beside discretization
            raise ConfigError(
                f"{src}: sweep.{key}: only solver.discretization = 'converged' "
                f"reads it, and no point of this study has that (its values "
                f"would all be one case); set or sweep solver.discretization"
            )


#: the sections whose keys ``[sweep]`` may sweep, with the dataclass of each
_SWEPT = {"scenario": Scenario, "solver": SolverOptions}


def _sweep_axes(
    src: str,
    sweep: dict,
    doc: dict,
    scenario: Scenario,
    solver: SolverOptions,
    sizes: tuple = (1, 1),
) -> tuple:
    """The ``[sweep]`` axes other than ``Q_mbit``: ``scenario.KEY = [v, ...]`` or
    ``solver.KEY = [v, ...]`` (a dotted TOML key, so ``sweep = {"solver": {"KEY": [...]}}``,
    or a quoted one, ``"solver.KEY"``).  Every value is validated like ``[scenario] KEY`` /
    ``[solver] KEY``; a key may not be both swept and set in its own table, and a value may
    not repeat.  ``sizes``: (techniques, Q values); an axis that would take the study beyond
    the cases limit is refused before its values are checked (that check is quadratic in
    their number).  Returns ``((full key, (value, ...)), ...)`` in file order."""
    from pipeline.study.limits import cases_problem  # local: the study checks stay import-light

    flat: list[tuple[str, str, Any]] = []
    for key, v in sweep.items():
        if key == "Q_mbit":
            continue
        section, _, name = key.partition(".")
        if section in _SWEPT and isinstance(v, dict) and not name:
            flat += [(section, n, vals) for n, vals in v.items()]
        elif section in _SWEPT and name:
            flat.append((section, name, v))
        elif section in _SWEPT:  # sweep.scenario = 5: the section, but not a table
            raise bad_value(src, f"sweep.{key}", v, f"a table of lists, sweep.{key}.KEY = [v, ...]")
        else:
            near = closest_keys(key, ["Q_mbit", *_SWEPT])
            hint = f" (did you mean sweep.{near[0]}?)" if near else ""
            raise ConfigError(
                f"{src}: unknown key 'sweep.{key}'{hint}; the sweep takes "
                f"Q_mbit and scenario.KEY or solver.KEY lists"
            )
    axes: list[tuple[str, tuple]] = []
    seen: set[str] = set()
    for section, name, vals in flat:
        full = f"{section}.{name}"
        cls = _SWEPT[section]
        if name not in {f.name for f in fields(cls)}:
            near = closest_keys(name, [f.name for f in fields(cls)])
            hint = f" (did you mean sweep.{section}.{near[0]}?)" if near else ""
            raise ConfigError(f"{src}: unknown key 'sweep.{full}'{hint}")
        if full in seen:
            raise ConfigError(f"{src}: sweep.{full} is given twice")
        seen.add(full)
        if name in doc.get(section, {}):
            raise ConfigError(
                f"{src}: sweep.{full} is swept and also set in [{section}]; keep one of them"
            )
        if not isinstance(vals, list) or not vals:
            raise bad_value(src, f"sweep.{full}", vals, f"a non-empty list of values of {full}")
        too_many = cases_problem(
            src,
            max(sizes[0], 1),
            max(sizes[1], 1),
            [(k, len(v)) for k, v in axes] + [(full, len(vals))],
        )
        if too_many is not None:
            raise ConfigError(too_many)
        base = scenario if section == "scenario" else solver
        checked = []
        for i, v in enumerate(vals):
            one = coerce_table(src, f"sweep.{section}", cls, {name: v}, base)
            value = getattr(one, name)
            if value in checked:
                raise bad_value(src, f"sweep.{full}[{i}]", v, "values that do not repeat")
            checked.append(value)
        axes.append((full, tuple(checked)))
    return tuple(axes)


def _deployments(src: str, doc: dict, kind: str) -> Deployments:
    """The checked ``[deployments]`` table (only with kind = "deployments", where it is
    required; q_U and q_I are then drawn, not given)."""
    from pipeline.study.limits import DEPLOYMENTS_MAX, LENGTH_MAX_M

    table = doc.get("deployments")
    if kind != "deployments":
        if table is not None:
            raise ConfigError(
                f'{src}: [deployments] needs kind = "deployments" (this study has kind = {kind!r})'
            )
        return Deployments()
    if table is None:
        raise ConfigError(
            f'{src}: kind = "deployments" needs a [deployments] table (count, '
            f"seed, K, W, area_m, placement)"
        )
    given = [k for k in ("q_U", "q_I") if k in doc.get("scenario", {})]
    if given:
        raise ConfigError(
            f"{src}: scenario.{given[0]} is drawn per deployment in a kind = "
            f'"deployments" study; remove it (K and W are set in [deployments])'
        )
    table = dict(table)
    area = table.pop("area_m", None)
    dep = coerce_table(src, "deployments", Deployments, table, Deployments())
    if area is not None:
        if (
            not isinstance(area, list)
            or len(area) != 2
            or any(isinstance(a, bool) or not isinstance(a, (int, float)) for a in area)
        ):
            raise bad_value(src, "deployments.area_m", area, "[width, depth] in metres")
        if not all(
            math.isfinite(as_float(src, "deployments.area_m", a, area))
            and 0 < float(a) <= LENGTH_MAX_M
            for a in area
        ):
            raise bad_value(
                src, "deployments.area_m", area, f"two numbers > 0 and at most {LENGTH_MAX_M:g} m"
            )
        dep = dataclasses.replace(dep, area_m=(float(area[0]), float(area[1])))
    if not 1 <= dep.count <= DEPLOYMENTS_MAX:
        raise bad_value(
            src,
            "deployments.count",
            dep.count,
            f"an integer from 1 to {DEPLOYMENTS_MAX:,} (README, Limits)",
        )
    if dep.seed < 0:
        raise bad_value(src, "deployments.seed", dep.seed, "an integer >= 0")
    if dep.K < 1:
        raise bad_value(src, "deployments.K", dep.K, "an integer >= 1")
    if dep.W < 0:
        raise bad_value(src, "deployments.W", dep.W, "an integer >= 0")
    if not dep.near_ue_radius_m > 0:
        raise bad_value(
            src, "deployments.near_ue_radius_m", dep.near_ue_radius_m, "a value > 0 [m]"
        )
    return dep


def _deployment_keys(i: int, sc):
    """``cause(fails, keys)`` for the size check of deployment ``i`` (scenario ``sc``): the
    deployment and the keys that drew it, whichever limit fails."""
    return lambda fails, keys: (
        f"deployment {i} (deployments.K = {sc.K}, deployments.W = {sc.W}, deployments.area_m)"
    )


def _check_deployment_study(src: str, study: Study) -> None:
    """Every deployment of the study checked like the scenario of an SCA study: the
    problem-size limits (K, W and the flight path of each drawn layout) and the physics."""
    from pipeline.study.deployments import scenarios
    from pipeline.study.limits import cases_problem, count_problem, study_size_problem

    dep = study.deployments
    if "matching" in study.techniques and dep.W == 0:
        raise ConfigError(
            f"{src}: techniques: 'matching' needs at least one IRS, but deployments.W = 0"
        )
    # from the numbers alone, before any layout is drawn
    too_big = count_problem(src, dep.K, dep.W, "deployments.K", "deployments.W") or cases_problem(
        src,
        len(study.techniques),
        len(study.Q_mbit),
        [("deployments.count", dep.count)],
        "lower deployments.count, or use fewer techniques or Q values",
    )
    if too_big is not None:
        raise ConfigError(too_big)
    check_chi_count(src, study.solver.chi_mbit, dep.K, " (deployments.K)")
    for i, sc in enumerate(scenarios(study)):
        one = dataclasses.replace(study, kind="sca", scenario=sc)
        too_big = study_size_problem(one, _deployment_keys(i, sc))
        if too_big is not None:
            raise ConfigError(too_big)
        validate_scenario(f"{src}: deployment {i}", sc)
