"""``python -m pipeline verify STUDY``: every finished case of an SCA study flown through
instantaneous channels (:mod:`pipeline.model.delivery`), one verification archive per case and
setting (docs/design.md sections 3 and 8).

A verification archive is an MCAP file of kind ``verify`` under ``<out>/<study>/verify/``,
named ``<technique>_Q<Q>_<los>-<blockage>[<cell>m]_<id>.mcap``, with the same integrity rules
as every archive (CRCs, content digest, identity): its id is the hash of the verified case's
id and the settings (:func:`pipeline.study.cases.verification_identity`), recomputed by every reader
from its own metadata.  Its one message on ``/verify/delivered``
(:func:`pipeline.store.messages.verification_message`) holds the data delivered in every flight and
the statistics.  Its ``case`` record also names the source archive and that archive's sha256
content digest, so a rerun reuses a verification only when it verified the archive that is
there now, with the same verifier code (:func:`pipeline.store.provenance.verifier_fingerprint`).
Each archive is written through ``NAME.mcap.partial`` and renamed when complete, so an
interrupted run loses no finished verification.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from pipeline.model.delivery import verify_plan
from pipeline.store import archive as _archive
from pipeline.store.casestore import CaseStore
from pipeline.store.messages import verification_message
from pipeline.store.provenance import provenance, verifier_fingerprint
from pipeline.study.cases import (
    VERIFY_DIR,
    Case,
    case_id,
    expand_study,
    verification_identity,
    verification_path,
)
from pipeline.study.schema import Study

EXIT_OK, EXIT_INCOMPLETE = 0, 1


def _current(path: Path, source_sha256: str) -> dict | None:
    """The verification message at ``path`` if it is a verified archive of the running
    verifier that verified the source archive with digest ``source_sha256``; else None."""
    if not path.is_file():
        return None
    try:
        arch = _archive.read_archive(path)
    except _archive.ArchiveError:
        return None
    if (
        arch.case.get("source_sha256") != source_sha256
        or arch.provenance.get("verifier_fingerprint") != verifier_fingerprint()
    ):
        return None
    return arch.verification


def verify_case(
    case: Case,
    meta: dict,
    res,
    settings: dict,
    out: Path,
    force: bool = False,
    argv=None,
    role: str | None = None,
) -> tuple[dict, str]:
    """Verify one archived case (its verified metadata ``meta`` and Result ``res``) with one
    setting; returns (the verification message, ``"computed"`` or ``"cached"``).
    ``role``: "search" or "check" for a verification of a reliability search
    (pipeline/study/reliability.py), recorded in its ``case`` record (a label: the id is
    the case's and the settings')."""
    path = verification_path(case, settings, out)
    source_sha = meta[_archive.INTEGRITY_RECORD]["sha256"]
    if not force:
        got = _current(path, source_sha)
        if got is not None:
            return got, "cached"
    t0 = time.perf_counter()
    d = verify_plan(
        case.scenario,
        res.technique,
        res.q_m,
        res.tau_s,
        res.eta_s,
        res.Q_mbit,
        flights=settings["flights"],
        los=settings["los"],
        blockage=settings["blockage"],
        blockage_cell_m=settings["blockage_cell_m"] or 0.0,
        seed=settings["seed"],
    )
    msg = verification_message(
        d, res.technique, case.solver.chi_mbit, res.energy_j, settings, time.perf_counter() - t0
    )
    vid = case_id(verification_identity(case.case_id, settings))
    rec = {
        "study": case.study,
        "case_id": vid,
        "technique": case.technique,
        "Q_mbit": case.Q_vector.tolist(),
        "solver": case.solver.to_dict(),
        "settings": dict(settings),
        "source_case_id": case.case_id,
        "source_archive": case.filename,
        "source_sha256": source_sha,
        **({"deployment": case.deployment} if case.deployment is not None else {}),
        # the verified case's start is in its id, which this archive's id hashes
        **({"start_case_id": case.start_id} if case.start_id is not None else {}),
        **({"reliability": role} if role is not None else {}),
        **({"reliability_step": case.step} if case.step is not None else {}),
    }
    prov = dict(provenance(argv), verifier_fingerprint=verifier_fingerprint())
    w = _archive.ArchiveWriter(path, rec, case.scenario.to_dict(), prov, kind="verify", root=out)
    try:
        w.on_verification(msg)
    except BaseException:
        w.abort()
        raise
    w.finish()
    return _archive.verification_from_message(msg), "computed"


def _fmt(v, digits: int = 4) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v) + "]"


def _run_arg(study) -> str:
    """What ``run`` takes for ``study``: its name when it is the bundled study of that name,
    else the path of its file (a study given by path is not found by its stem)."""
    from pipeline.study.load import STUDIES_DIR

    src = Path(study.source) if study.source else None
    bundled = STUDIES_DIR / f"{study.name}.toml"
    if src is None or (bundled.is_file() and src.resolve() == bundled.resolve()):
        return study.name
    return str(src)


def verify_study(
    study: Study, out: Path, settings: list[dict], force: bool = False, log=print
) -> int:
    """Verify every finished case of ``study`` under ``out`` with each of ``settings``
    (:meth:`pipeline.study.schema.VerifySettings.settings`).  A case archived only in another
    study's folder (fig7's cases are fig3's) is read from there
    (:meth:`pipeline.store.casestore.CaseStore.archived`); its verification records the
    source's file name and sha256 digest, by which the report finds it again.  Prints one
    line per case and
    setting.  Returns 0 when every case was verified, 1 when some case has no finished,
    verified archive, or another process was writing one of its verifications (each named
    on stderr)."""
    t0 = time.perf_counter()
    cases = expand_study(study)
    missing = []  # a line per case without a finished archive, or busy verification
    unread = 0  # cases without a finished, verified archive
    hows = []
    n = len(cases) * len(settings)
    i = 0
    log(
        f"verify {study.name}: {len(cases)} cases x {len(settings)} settings -> "
        f"{Path(out) / study.name / VERIFY_DIR}"
    )
    store = CaseStore(out)
    for case in cases:
        src = store.archived(case)  # its own folder's, else another study's copy
        try:
            meta, res = _archive.read_verified(src)
        except _archive.ArchiveError as e:
            missing.append(str(e))
            unread += 1
            i += len(settings)
            continue
        for s in settings:
            i += 1
            try:
                msg, how = verify_case(case, meta, res, s, out, force)
            except _archive.ArchiveBusy as e:  # another `verify` is writing this one now
                missing.append(f"{e}; verify again when it is done")
                continue
            hows.append(how)
            tag = f"{s['los']}/{s['blockage']}"
            log(
                f"[{i}/{n}] {case.label()} {tag} [{how}]: planned "
                f"{_fmt(msg['planned_mbit'])} Mbit, mean {_fmt(msg['mean_mbit'])} "
                f"(se {_fmt(msg['mean_se_mbit'], 2)}), 5th pct {_fmt(msg['p5_mbit'])}, "
                f"P(>= Q) {_fmt(msg['p_met'], 3)}"
            )
    log(
        f"verify {study.name}: {hows.count('computed')} computed, {hows.count('cached')} "
        f"cached, {time.perf_counter() - t0:.1f} s"
    )
    if cases and unread == len(cases):
        log(
            f"verify {study.name}: none of its {len(cases)} cases has a finished archive under "
            f"{out}; run the study first (python -m pipeline run {_run_arg(study)} "
            f"--out {out})",
            file=sys.stderr,
        )
        return EXIT_INCOMPLETE
    for line in missing:
        log(f"not verified: {line}", file=sys.stderr)
    if missing:
        log(
            f"verify {study.name}: {len(missing)} case(s) or verification(s) not done; run the "
            f"study first (python -m pipeline run {_run_arg(study)} --out {out}), then verify "
            f"again",
            file=sys.stderr,
        )
        return EXIT_INCOMPLETE
    return EXIT_OK
