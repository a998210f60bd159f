"""The outcome of a validation: `verdict` (the failed checks), `Report`, `write_report`
(report.html, report.json, PNGs and the cached references, staged) and `render_html`."""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..color import LUMA
from .bake import Bake
from .defaults import DISPERSION_MIN, FAIL_RMSE, FAIL_RMSE_DENOISED, TRUNCATION_FLAG, Thresholds
from .images import _DIVERGING, _png_display, colormap
from .reference import REFERENCE_FILE, REFERENCE_UNBOUNDED_FILE, Reference

REPORT_FORMAT = "baker-validation"


@dataclass
class Report:
    passed: bool
    failures: list
    data: dict
    report_dir: Path | None


def verdict(texel: dict, camera: dict | None, th: Thresholds) -> list[str]:
    """The failed checks, one line each (empty: the bake passes)."""
    out = []

    def check(subject, st):
        if abs(st["bias"]) > th.bias:
            out.append(f"{subject}: bias {st['bias']:+.1%} (limit ±{th.bias:.1%})")
        if st["rmse"] > rmse_limit:
            out.append(f"{subject}: relative RMSE {st['rmse']:.1%} (limit {rmse_limit:.1%})")
        if judge_z and 1 - st["z_pass"] > th.z_fail:
            out.append(f"{subject}: {1 - st['z_pass']:.2%} of texels fail the Z-test "
                       f"(|z| > {texel['z_critical']:.2f}; limit {th.z_fail:.2%})")
        if judge_z and st.get("mean_z2", 1.0) < DISPERSION_MIN:
            out.append(f"{subject}: smoother than its own sample variance allows (mean z² "
                       f"{st['mean_z2']:.2f} < {DISPERSION_MIN}): blurred or filtered after baking?")
        al = st.get("alignment", {})
        if al.get("aligned") is False:
            tc = texel["t_critical_alignment"]
            axes = [f"{'+' if al['shift'][k] > 0 else '-'}{'xy'[k]}" for k in (0, 1)
                    if abs(al["t"][k]) > tc]
            out.append(f"{subject}: the error follows the lighting gradient, as if the lightmap "
                       f"were offset from Cycles along {' and '.join(axes)} "
                       f"(t = {al['t'][0]:+.1f}, {al['t'][1]:+.1f}; limit ±{tc:.1f})")

    for a in texel["atlases"]:
        judge_z = a.get("variance_from_bake", False)
        rmse_limit = th.rmse if th.rmse is not None else (
            FAIL_RMSE_DENOISED if a.get("denoised") else FAIL_RMSE)
        if a["texels"]:
            check(f"atlas {a['index']}", a)
        for name, st in a["objects"].items():
            if st.get("judged"):
                check(f'object "{name}"', st)
    for cam in (camera or {}).get("cameras", []):
        if cam["delta_e"]["mean"] > th.delta_e:
            out.append(f'camera "{cam["name"]}": mean ΔE2000 {cam["delta_e"]["mean"]:.2f} '
                       f"(limit {th.delta_e:.2f})")
    return out



def _strip(x):
    """JSON-ready copy of the report data (no arrays, no private keys)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [_strip(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else (1e308 if x > 0 else -1e308)
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _strip(x.item())
    return x


def write_report(report: Report, bake: Bake, ref: Reference, cam_images: dict,
                 unbounded: Reference | None = None) -> None:
    """report.html, report.json, PNGs and the cached references (the unbounded one of a capped
    bake too), into a staged folder."""
    from ..io import preview, staged_directory, write_json, write_png

    d = report.data
    with staged_directory(report.report_dir) as stage:
        ref.save(stage / REFERENCE_FILE)
        if unbounded is not None:
            unbounded.save(stage / REFERENCE_UNBOUNDED_FILE)
        for a in d["texel"]["atlases"]:
            im = a.get("_images")
            if im is None:
                continue
            i = a["index"]
            c_rgb = im["cycles_rgb"]
            lum = c_rgb @ LUMA.astype(np.float32)
            lit = lum[im["covered"]]
            p99 = float(np.percentile(lit[lit > 0], 99)) if (lit > 0).any() else 1.0
            exposure = 0.8 / p99 if p99 > 0 else 1.0
            files = {"baker": f"atlas_{i:02d}_baker.png", "cycles": f"atlas_{i:02d}_cycles.png",
                     "z": f"atlas_{i:02d}_z.png", "relative": f"atlas_{i:02d}_relative.png"}
            write_png(stage / files["baker"], preview(bake.lightmaps[i], exposure))
            write_png(stage / files["cycles"], preview(c_rgb, exposure))
            zc = d["texel"]["z_critical"]
            zt = np.abs(im["z"]) / zc
            zimg = colormap(np.where(np.isfinite(zt), np.minimum(zt, 1.0), zt))
            zimg[np.abs(im["z"]) > zc] = (0, 255, 255)
            zimg[~im["covered"]] = (0, 0, 0)
            write_png(stage / files["z"], zimg)
            rimg = colormap(np.clip(im["rel"], -0.25, 0.25) / 0.5 + 0.5, _DIVERGING)
            rimg[~im["covered"]] = (0, 0, 0)
            write_png(stage / files["relative"], rimg)
            a["images"] = files
        for k, cam in enumerate((d.get("camera") or {}).get("cameras", [])):
            a, b, de, fl = cam_images[cam["name"]]
            files = {"baker": f"camera_{k:02d}_baker.png", "cycles": f"camera_{k:02d}_cycles.png",
                     "delta_e": f"camera_{k:02d}_delta_e.png", "flip": f"camera_{k:02d}_flip.png"}
            write_png(stage / files["baker"], _png_display(b))
            write_png(stage / files["cycles"], _png_display(a))
            write_png(stage / files["delta_e"], colormap(de / 10.0))
            write_png(stage / files["flip"], colormap(fl))
            cam["images"] = files
        write_json(stage / "report.json", _strip(d))
        (stage / "report.html").write_text(render_html(_strip(d)))


# ----------------------------------------------------------------------------- HTML

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{margin:0 0 8px} .pass{color:#0a7d2c} .fail{color:#b00020}
.verdict{font-size:20px;font-weight:600;margin:8px 0 16px}
table{border-collapse:collapse;margin:8px 0 16px} td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#eee} td:first-child,th:first-child{text-align:left}
td.bad{background:#fdd;color:#900;font-weight:600}
.row{display:flex;gap:12px;flex-wrap:wrap;align-items:flex-start}
figure{margin:0;background:#fff;border:1px solid #ddd;padding:6px}
figure img{display:block;width:320px;image-rendering:pixelated}
figcaption{font-size:12px;color:#555;max-width:320px}
.small{font-size:12px;color:#555}
"""


def _fmt(v, pct=False, digits=3):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if pct:
        return f"{v * 100:+.2f} %" if pct == "signed" else f"{v * 100:.2f} %"
    return f"{v:.{digits}g}"


def render_html(d: dict) -> str:
    esc = html.escape
    th = d["thresholds"]
    ok = d["passed"]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>baker validation</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>baker validation</h1>",
             f"<div class='small'>bake: {esc(d['bake'])}</div>",
             f"<div class='verdict {'pass' if ok else 'fail'}' id='verdict'>"
             f"{'PASS' if ok else 'FAIL'}</div>"]
    if d["failures"]:
        parts.append("<ul id='failures'>" + "".join(f"<li class='fail'>{esc(f)}</li>" for f in d["failures"]) + "</ul>")
    for w in d.get("warnings", []):
        parts.append(f"<p class='small'>warning: {esc(w)}</p>")
    s = d["settings"]
    tx = d["texel"]
    parts.append(
        f"<p class='small'>Thresholds: |bias| ≤ {th['bias']:.1%}, relative RMSE ≤ "
        f"{'auto' if th['rmse'] is None else format(th['rmse'], '.1%')}, "
        f"Z-test failures ≤ {th['z_fail']:.2%} (Šidák α = {th['alpha']}, |z| ≤ {tx['z_critical']:.2f} "
        f"over {tx['texels_compared']} texels), mean ΔE2000 ≤ {th['delta_e']:.2f}. "
        f"Cycles: {s['seeds']} seeds × {s['spp_per_seed']} spp per texel, {s['spp']} spp per pixel, "
        f"{s['bounces']} bounces; bake: {tx['bake_samples']} samples, "
        f"{'unbounded' if s.get('bake_bounces') is None else 'bounce cap %d' % s['bake_bounces']}. "
        f"Time {d['timing']['seconds']:.1f} s"
        f"{' (reference reused)' if s['reference_reused'] else ''}.</p>")
    parts.append("<h2>Texel space</h2>")
    parts.append("<p class='small'>Compared texels: valid, not moved by the leak guard, centre inside "
                 "the triangle, fully covered, and more than two texel widths from an emitter. "
                 "Bias = Σbaker/ΣCycles − 1; RMSE corrected for Cycles' own noise, relative to the "
                 "mean; Z = (baker − Cycles)/σ. Luminance.</p>")
    tr = d.get("truncation")
    if tr:
        flag = f" <b>(over {TRUNCATION_FLAG:.0%})</b>" if tr["flagged"] else ""
        parts.append(f"<p id='truncation'>Truncation gap: {tr['gap']:+.2%} ± {tr['gap_stderr']:.2%}"
                     f"{flag}: Cycles at the bake's bounce cap of {tr['bake_bounces']} against Cycles "
                     f"at {tr['reference_bounces']} bounces ({tr['seeds']} seeds × {tr['spp_per_seed']} spp) "
                     f"over {tr['texels']} texels, i.e. how much darker the bake is because of its "
                     f"cap. Information, not judged: the bake is compared with Cycles at its cap.</p>")
    for a in tx["atlases"]:
        if a.get("denoised") and "raw" in a:
            parts.append(f"<p class='small'>Atlas {a['index']} is denoised: bias, RMSE and alignment "
                         f"judge the denoised lightmap, the Z-test and dispersion the raw bake beside "
                         f"it (raw: bias {a['raw']['bias']:+.2%}, RMSE {a['raw']['rmse']:.1%}).</p>")

    def cells(st):
        def c(v, limit, kind):
            bad = v is not None and limit is not None and st.get("judged", True) and (
                abs(v) > limit if kind == "bias" else (v > limit if kind == "rmse" else (1 - v) > limit))
            txt = _fmt(v, "signed" if kind == "bias" else True)
            return f"<td class='bad'>{txt}</td>" if bad else f"<td>{txt}</td>"
        return (f"<td>{st.get('texels', 0)}</td>" + c(st.get("bias"), th["bias"], "bias")
                + c(st.get("rmse"), th["rmse"], "rmse") + c(st.get("z_pass"), th["z_fail"], "z")
                + f"<td>{st.get('z_fail_count', '–')}</td><td>{_fmt(st.get('baker_mean'))}</td>"
                f"<td>{_fmt(st.get('cycles_mean'))}</td>")

    head = ("<tr><th>object</th><th>texels</th><th>bias</th><th>rel. RMSE</th><th>Z pass</th>"
            "<th>Z fails</th><th>baker mean</th><th>Cycles mean</th><th>failing texels (x0,y0–x1,y1)</th></tr>")
    for a in tx["atlases"]:
        i = a["index"]
        parts.append(f"<h3>Atlas {i} ({a['width']}×{a['height']})</h3>")
        im = a.get("images", {})
        if im:
            parts.append("<div class='row'>"
                         f"<figure><img src='{im['baker']}' alt='baker atlas {i}'>"
                         "<figcaption>baker</figcaption></figure>"
                         f"<figure><img src='{im['cycles']}' alt='Cycles atlas {i}'>"
                         "<figcaption>Cycles (mean of seeds, same exposure)</figcaption></figure>"
                         f"<figure><img src='{im['z']}' alt='Z map atlas {i}'>"
                         "<figcaption>|z| / z_crit, 0 … 1 (cyan: fails; grey: not compared)</figcaption></figure>"
                         f"<figure><img src='{im['relative']}' alt='relative difference atlas {i}'>"
                         "<figcaption>baker/Cycles − 1, blue −25 % … red +25 %</figcaption></figure>"
                         "</div>")
        parts.append(f"<p class='small'>baker variance: {esc(a['variance_source'])}; "
                     f"bias ± {a.get('bias_stderr', 0):.2%} (1σ)</p>")
        parts.append("<table>" + head + f"<tr><td><b>atlas {i}</b></td>{cells(a)}<td></td></tr>")
        for name, st in a["objects"].items():
            note = st.get("note") or ("" if st.get("judged") else "too few texels to judge")
            box = st.get("failing_box")
            extra = f"{box[0]},{box[1]}–{box[2]},{box[3]}" if box else esc(note)
            parts.append(f"<tr><td>{esc(name)}</td>{cells(st)}<td>{extra}</td></tr>")
        parts.append("</table>")
    parts.append("<h3>Worst texels</h3><table><tr><th>object</th><th>atlas</th><th>x</th><th>y</th>"
                 "<th>baker</th><th>Cycles</th><th>σ</th><th>z</th><th>relative</th></tr>")
    for r in tx["worst_texels"]:
        parts.append(f"<tr><td>{esc(r['object'])}</td><td>{r['atlas']}</td><td>{r['x']}</td><td>{r['y']}</td>"
                     f"<td>{_fmt(r['baker'])}</td><td>{_fmt(r['cycles'])}</td><td>{_fmt(r['sigma'])}</td>"
                     f"<td>{r['z']:+.1f}</td><td>{_fmt(r['relative'], 'signed')}</td></tr>")
    parts.append("</table>")
    cam = d.get("camera")
    if cam:
        vt = cam["view_transform"]
        parts.append("<h2>Camera space</h2>")
        parts.append(f"<p class='small'>View transform: {esc(vt['view'])} (look {esc(str(vt['look']))}, "
                     f"exposure {vt['exposure']}, gamma {vt['gamma']}), display {esc(vt['display'])}. "
                     f"Cycles: diffuse scene, full GI, {cam['reference_spp']} spp; baker: emission = "
                     f"albedo × lightmap, {cam['lightmapped_spp']} spp.</p>")
        parts.append("<table><tr><th>camera</th><th>ΔE mean</th><th>ΔE p50</th><th>ΔE p95</th>"
                     "<th>ΔE p99</th><th>FLIP mean</th><th>FLIP p95</th><th>FLIP p99</th></tr>")
        for c in cam["cameras"]:
            de, fl = c["delta_e"], c["flip"]
            bad = de["mean"] > th["delta_e"]
            parts.append(f"<tr><td>{esc(c['name'])}</td><td{' class=bad' if bad else ''}>{de['mean']:.2f}</td>"
                         f"<td>{de['p50']:.2f}</td><td>{de['p95']:.2f}</td><td>{de['p99']:.2f}</td>"
                         f"<td>{fl['mean']:.3f}</td><td>{fl['p95']:.3f}</td><td>{fl['p99']:.3f}</td></tr>")
        parts.append("</table>")
        for c in cam["cameras"]:
            im = c.get("images", {})
            if not im:
                continue
            n = esc(c["name"])
            parts.append(f"<h3>{n}</h3><div class='row'>"
                         f"<figure><img src='{im['baker']}' alt='baker {n}'>"
                         "<figcaption>baker (lightmapped)</figcaption></figure>"
                         f"<figure><img src='{im['cycles']}' alt='Cycles {n}'>"
                         "<figcaption>Cycles (full GI)</figcaption></figure>"
                         f"<figure><img src='{im['delta_e']}' alt='Delta E {n}'>"
                         "<figcaption>ΔE2000, 0 … 10</figcaption></figure>"
                         f"<figure><img src='{im['flip']}' alt='FLIP {n}'><figcaption>FLIP, 0 … 1</figcaption></figure>"
                         "</div>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
