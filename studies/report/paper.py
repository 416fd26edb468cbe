"""The paper's section-4 numbers (:data:`PAPER`) beside the runs', and its qualitative
findings, each checked: "holds" / "does not hold" / "not run", with the numbers.
"""
from __future__ import annotations

from .analysis import ROTATION_RATIO, by_path
from .render import angle, kpa, md_table, pct
from .runs import PATHS

# The paper's section-4 numbers: Guo & Zhao (2016), "3D multiscale modeling of strain
# localization in granular media", section 4 (its text and figures). value None: the text
# gives no number (only the figure or a trend); "text" is what the paper says, "source" where.
PAPER = {
    "ctc_peak": {"value": 311e3, "text": "311 kPa", "source": "§4.1, Fig. 6 (cube)"},
    "ctc_peak_strain": {"value": 0.025, "text": "2.5 % (softening sets in)",
                        "source": "§4.1, Fig. 6"},
    "pbc_peak": {"value": 411e3, "text": "411 kPa", "source": "§4.1, Fig. 6"},
    "pbc_peak_strain": {"value": 0.015, "text": "1.5 % (softening sets in)",
                        "source": "§4.1, Fig. 6"},
    "cte_min": {"value": None, "text": "minimum at ε_a = −0.3 % (value only in the figure)",
                "source": "§4.1, Fig. 6"},
    "cte_min_strain": {"value": -0.003, "text": "−0.3 %", "source": "§4.1, Fig. 6"},
    "cte_residual": {"value": 26e3, "text": "26 kPa (cube; the cylinder keeps rising)",
                     "source": "§4.1, Fig. 6"},
    "ctc_max_eps_q": {"value": 0.33, "text": "0.33 (inner centre; 0.21 on the surface)",
                      "source": "§4.2, Fig. 8(a)"},
    "cte_max_eps_q": {"value": 0.12, "text": "0.12 (at a corner, boundary effect)",
                      "source": "§4.2, Fig. 8(b)"},
    "pbc_max_eps_q": {"value": 0.51, "text": "0.51", "source": "§4.2, Fig. 8(c)"},
    "ctc_weak_drop": {"value": None, "text": "lower peak; the drop is intermediate "
                      "(values only in the figure)", "source": "§4.1, Fig. 7"},
    "pbc_weak_drop": {"value": None, "text": "lower peak; the largest drop of the three",
                      "source": "§4.1, Fig. 7"},
    "cte_weak_drop": {"value": None, "text": "lower valley; negligibly small difference",
                      "source": "§4.1, Fig. 7"},
    # Fig. 12 measures the angle to the minor stress direction: horizontal in CTC and PBC,
    # vertical in CTE; the text gives the trend only
    "ctc_band_angle": {"value": None, "text": "largest of the three (values only in the "
                       "figure; diagonal plane below the surface)", "source": "§4.2, Fig. 12"},
    "pbc_band_angle": {"value": None, "text": "below CTC, marginally above CTE",
                       "source": "§4.2, Fig. 12"},
    "cte_band_angle": {"value": None, "text": "smallest (weak cube; the uniform cube has no band)",
                       "source": "§4.2, Fig. 12"},
    "ctc_inside_eps_v": {"value": -0.0633, "text": "−6.33 % (point A); outside (B): −2.55 %",
                         "source": "§4.3, Fig. 13(a)"},
    "ctc_outside_eps_v": {"value": -0.0255, "text": "−2.55 %", "source": "§4.3, Fig. 13(a)"},
    "pbc_inside_eps_v": {"value": -0.087, "text": "−8.7 % (point A)", "source": "§4.3, Fig. 13(a)"},
    "pbc_inside_q": {"value": (255e3, 118e3), "text": "peak q 255 kPa, residual 118 kPa (point A)",
                     "source": "§4.3, Fig. 13(b)"},
    "pbc_rotation": {"value": 0.3, "text": "|θ| ≈ 0.3 rad inside the bands",
                     "source": "§4.2, Fig. 11(c)"},
    "cte_rotation": {"value": 0.04, "text": "max |θ| ≈ 0.04 rad (near the platens)",
                     "source": "§4.2, Fig. 11(b)"},
}


def _row(quantity: str, key: str, ours: str) -> tuple:
    """A row of the paper table: what, the paper's text and source (PAPER[key]), ours."""
    return (quantity, PAPER[key]["text"], PAPER[key]["source"], ours)


def _ours(reports, path: str, fn, weak: bool = False) -> str:
    """fn(the uniform (weak) ``path`` cube's report) and the run's label; "not run" without
    such a run, "not stored" when the run lacks what fn reads."""
    rr = by_path(reports, path, weak)
    if rr is None:
        return "not run"
    try:
        return f"{fn(rr)} ({rr.run.label})"
    except (TypeError, KeyError, AttributeError):
        return "not stored"


def _weak_drop(reports, path: str) -> str:
    """Peak (CTE: valley) of the uniform cube → the weak cube, as a relative drop (Fig. 7)."""
    u, w = by_path(reports, path), by_path(reports, path, weak=True)
    if u is None or w is None:
        return "not run (no " + " and no ".join(
            n for n, r in ((f"uniform {path.upper()} cube", u), (f"weak {path.upper()} cube", w))
            if r is None) + ")"
    key = "min" if path == "cte" else "peak"
    drop = (u.curve[key] - w.curve[key]) / u.curve[key]
    return (f"{'valley' if path == 'cte' else 'peak'} {kpa(u.curve[key])} → "
            f"{kpa(w.curve[key])} ({100 * drop:+.1f} % drop)")


def _band_row(reports, path: str) -> tuple:
    """The band angle to the minor stress direction (Fig. 12); CTE falls back to the weak
    cube when there is no uniform one (the paper's uniform CTE cube has no band)."""
    key = f"{path}_band_angle"
    if path == "cte" and by_path(reports, path) is None and by_path(reports, path, True):
        return _row(f"{path.upper()} band angle to the minor stress direction (weak cube)", key,
                    _ours(reports, path, lambda r: f"{angle(r.band, 'angle_to_minor')} (dip "
                          f"{angle(r.band, 'dip')})", weak=True))
    return _row(f"{path.upper()} band angle to the minor stress direction", key,
                _ours(reports, path, lambda r: f"{angle(r.band, 'angle_to_minor')} (dip "
                      f"{angle(r.band, 'dip')})"
                      + (", diffuse: no band" if r.band["diffuse"] else "")))


def paper_table(reports) -> list[str]:
    """The paper's section-4 numbers (PAPER) beside the runs' (uniform cubes; weak cubes
    for the drop), as a Markdown table."""
    def ours(path, fn):
        return _ours(reports, path, fn)
    rows = [
        _row("CTC peak σ_a", "ctc_peak", ours("ctc", lambda r: kpa(r.curve["peak"]))),
        _row("CTC ε_a at the peak", "ctc_peak_strain",
             ours("ctc", lambda r: pct(r.curve["peak_strain"]))),
        _row("PBC peak σ_a", "pbc_peak", ours("pbc", lambda r: kpa(r.curve["peak"]))),
        _row("PBC ε_a at the peak", "pbc_peak_strain",
             ours("pbc", lambda r: pct(r.curve["peak_strain"]))),
        _row("CTE minimum σ_a", "cte_min",
             ours("cte", lambda r: f"{kpa(r.curve['min'])} at {pct(r.curve['min_strain'])}")),
        _row("CTE residual σ_a (last quarter of the strain)", "cte_residual",
             ours("cte", lambda r: kpa(r.curve["residual"]))),
    ]
    rows += [_row(f"{path.upper()} maximum ε_q, final stage", f"{path}_max_eps_q",
                  ours(path, lambda r: f"{r.stats['max']:.3f} at |ε_a| = "
                       f"{pct(abs(r.curve['final_strain']), 1)}")) for path in PATHS]
    rows += [_row(f"{path.upper()} weak-versus-uniform drop", f"{path}_weak_drop",
                  _weak_drop(reports, path)) for path in PATHS]
    rows += [_band_row(reports, path) for path in PATHS]
    rows += [
        _row("CTC ε_v at the inside / outside point, final", "ctc_inside_eps_v",
             ours("ctc", lambda r: f"{pct(r.hist['inside']['eps_v'][-1])} / "
                  f"{pct(r.hist['outside']['eps_v'][-1])}")),
        _row("PBC ε_v at the inside point, final", "pbc_inside_eps_v",
             ours("pbc", lambda r: pct(r.hist["inside"]["eps_v"][-1]))),
        _row("PBC q at the inside point: peak, residual", "pbc_inside_q",
             ours("pbc", lambda r: f"{kpa(r.hist['inside']['q'].max())}, "
                  f"{kpa(r.hist['inside']['q'][-1])}")),
        _row("PBC mean |θ| in the band (top 20 % ε_q)", "pbc_rotation",
             ours("pbc", lambda r: f"{r.rotation['inside']:.3f} rad "
                  f"(max {r.rotation['max']:.3f})")),
        _row("CTE maximum |θ|", "cte_rotation",
             ours("cte", lambda r: f"{r.rotation['max']:.3f} rad")),
    ]
    return md_table(("quantity", "paper", "source (Guo & Zhao 2016)", "this project (run)"), rows)


def _missing(**runs) -> str:
    return "no uniform " + " or ".join(k.upper() for k, v in runs.items() if v is None) + " cube"


def _pbc_above_ctc(ctc, pbc) -> str:
    """§4.1: the PBC peak is above the CTC peak, and softening sets in earlier."""
    name = "**PBC peak above the CTC peak, softening earlier** (§4.1)"
    if ctc is None or pbc is None:
        return f"- {name}: not run ({_missing(ctc=ctc, pbc=pbc)})."
    a, b = pbc.curve, ctc.curve
    ok = a["peak"] > b["peak"] and a["peak_strain"] < b["peak_strain"]
    return (f"- {name}: {'holds' if ok else 'does not hold'}: PBC {kpa(a['peak'])} at "
            f"{pct(a['peak_strain'])}, CTC {kpa(b['peak'])} at {pct(b['peak_strain'])} "
            f"(drop peak→final: PBC {100 * a['softening']:.0f} %, CTC "
            f"{100 * b['softening']:.0f} %).")


def _cte_diffuse(ctc, cte, pbc) -> str:
    """§4.2: CTE fails diffusely, with the smallest maximum ε_q of the three."""
    name = "**CTE fails diffusely, with the smallest maximum ε_q** (§4.2)"
    others = [r for r in (ctc, pbc) if r is not None and r.stats]
    if cte is None or not cte.stats or not others:
        why = _missing(cte=cte) if cte is None else (
            "no ε_q field of the CTE run" if not cte.stats else _missing(ctc=None, pbc=None))
        return f"- {name}: not run ({why})."
    ok = cte.band["diffuse"] and all(cte.stats["max"] < r.stats["max"] for r in others)
    cmp_ = ", ".join(f"{r.run.test.upper()} {r.stats['max']:.3f}" for r in others)
    return (f"- {name}: {'holds' if ok else 'does not hold'}: CTE max ε_q "
            f"{cte.stats['max']:.3f} (max/median {cte.stats['max_over_median']:.2f}, "
            f"{'diffuse' if cte.band['diffuse'] else 'banded'}) against {cmp_}.")


def _weak_lowers_peak(reports) -> str:
    """§4.1, Fig. 7: weak elements lower the peak (CTE: the valley) of each loading."""
    parts, any_pair, all_ok = [], False, True
    for path in PATHS:
        u, w = by_path(reports, path), by_path(reports, path, weak=True)
        if u is None or w is None:
            parts.append(f"{path.upper()} not run")
            continue
        any_pair = True
        key = "min" if path == "cte" else "peak"
        ok = w.curve[key] < u.curve[key]
        all_ok &= ok
        parts.append(f"{path.upper()} {'valley' if key == 'min' else 'peak'} "
                     f"{kpa(u.curve[key])} uniform, {kpa(w.curve[key])} weak "
                     f"({'lower' if ok else 'not lower'})")
    verdict = ("holds" if all_ok else "does not hold") if any_pair else "not run"
    return (f"- **Weak elements lower the peak (CTE: the valley)** (§4.1, Fig. 7): {verdict}: "
            + "; ".join(parts) + ".")


def _rotation_in_bands(reports) -> str:
    """§4.2, Fig. 11: particle rotation (eq. 16) concentrates in the bands, per banded run."""
    parts, vals = [], []
    for rr in reports:
        if rr.rotation is None:
            parts.append(f"{rr.run.label}: not stored")
            continue
        if rr.band["diffuse"]:
            parts.append(f"{rr.run.label}: no band (diffuse ε_q field), not applicable")
            continue
        r = rr.rotation
        ok = r["ratio"] >= ROTATION_RATIO
        vals.append(ok)
        parts.append(f"{rr.run.label}: {r['inside']:.4f} rad at the top-20 % ε_q points vs "
                     f"{r['rest']:.4f} rad elsewhere (×{r['ratio']:.2f}, "
                     f"{'holds' if ok else 'does not hold'})")
    verdict = "not run" if not vals else ("holds" if all(vals) else
                                          "holds in part" if any(vals) else "does not hold")
    return (f"- **Particle rotation concentrates in the bands** (§4.2, Fig. 11; criterion: "
            f"mean |θ| inside ≥ {ROTATION_RATIO}× the rest): {verdict}: " + "; ".join(parts) + ".")


def findings(reports) -> list[str]:
    """The paper's qualitative findings, each 'holds' / 'does not hold' / 'not run'."""
    ctc, cte, pbc = (by_path(reports, p) for p in PATHS)
    return [_pbc_above_ctc(ctc, pbc), _cte_diffuse(ctc, cte, pbc), _weak_lowers_peak(reports),
            _rotation_in_bands(reports)]
