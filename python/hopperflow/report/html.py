"""``report.html``: the reproduction's report as one self-contained page (no network: every
figure is inlined as a PNG data URI, the scripts are written here, no library is fetched).

It holds the findings table, every figure of ``figures/`` (zoomable: mouse wheel or the +/-
buttons, drag to pan, double-click to reset) and a 3-D view of snapshots drawn on a canvas
(drag to turn, wheel to zoom): the tracer band of Fig. 1 (all grains at the first tracer time,
the band in colour; the band alone at the later times) and, where a jam run jammed, its last
state with the arch (the lowest grain of each column over the aperture, a heuristic named as
such) in colour. The page's script sets ``data-status="ok"`` on ``<body>`` once everything is
drawn, or the error's text (``window.onerror``), which the browser test reads.

:func:`write_html` is called by :func:`hopperflow.report.write_report` after ``report.md``.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["arch_grains", "scenes", "write_html"]

FloatArray = NDArray[np.float64]

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;color:#222;padding:0 1em}
table{border-collapse:collapse;font-size:0.9em}td,th{border:1px solid #bbb;padding:4px 6px;vertical-align:top}
th{background:#eee}.verdict{font-weight:bold;white-space:nowrap}
.fig{border:1px solid #ccc;margin:0.5em 0 1.5em 0;overflow:hidden;position:relative;height:460px;background:#fff;cursor:grab}
.fig img{position:absolute;left:0;top:0;transform-origin:0 0;user-select:none;-webkit-user-drag:none}
.tools{position:absolute;right:6px;top:6px;z-index:2}.tools button{margin-left:2px}
canvas{border:1px solid #ccc;background:#fafafa;cursor:grab}.scene{margin-bottom:1.5em}
"""

_JS = r"""
(function(){
  function fail(msg){document.body.setAttribute('data-status','error: '+msg);}
  window.onerror=function(m,src,line){fail(m+' at '+line);};
  function zoomable(div){
    var img=div.querySelector('img'),s=1,x=0,y=0,drag=null;
    function fit(){var w=div.clientWidth,h=div.clientHeight;s=Math.min(w/img.naturalWidth,h/img.naturalHeight);
      x=(w-img.naturalWidth*s)/2;y=(h-img.naturalHeight*s)/2;apply();}
    function apply(){img.style.transform='translate('+x+'px,'+y+'px) scale('+s+')';}
    function zoom(f,cx,cy){x=cx-(cx-x)*f;y=cy-(cy-y)*f;s*=f;apply();}
    div.addEventListener('wheel',function(e){e.preventDefault();var r=div.getBoundingClientRect();
      zoom(e.deltaY<0?1.2:1/1.2,e.clientX-r.left,e.clientY-r.top);},{passive:false});
    div.addEventListener('mousedown',function(e){drag=[e.clientX-x,e.clientY-y];});
    window.addEventListener('mouseup',function(){drag=null;});
    div.addEventListener('mousemove',function(e){if(drag){x=e.clientX-drag[0];y=e.clientY-drag[1];apply();}});
    div.addEventListener('dblclick',fit);
    div.querySelector('.zin').onclick=function(){zoom(1.25,div.clientWidth/2,div.clientHeight/2);};
    div.querySelector('.zout').onclick=function(){zoom(0.8,div.clientWidth/2,div.clientHeight/2);};
    div.querySelector('.zfit').onclick=fit;
    if(img.complete){fit();}else{img.onload=fit;}
  }
  function Scene(canvas,scene){
    var ctx=canvas.getContext('2d'),yaw=0.6,pitch=0.35,zoom=1,frame=0,drag=null;
    var info=canvas.parentNode.querySelector('.info');
    function draw(){
      var f=scene.frames[frame],W=canvas.width,H=canvas.height,pts=f.x,n=pts.length/3;
      var cy=Math.cos(yaw),sy=Math.sin(yaw),cp=Math.cos(pitch),sp=Math.sin(pitch);
      var c=scene.center,sc=zoom*Math.min(W,H)/scene.extent;
      var order=new Array(n),px=new Float64Array(n),py=new Float64Array(n),pz=new Float64Array(n);
      for(var i=0;i<n;i++){
        var X=pts[3*i]-c[0],Y=pts[3*i+1]-c[1],Z=pts[3*i+2]-c[2];
        var x1=cy*X-sy*Y,y1=sy*X+cy*Y;           // turn about the vertical axis
        var d=cp*y1-sp*Z,u=sp*y1+cp*Z;            // tilt
        px[i]=W/2+sc*x1;py[i]=H/2-sc*u;pz[i]=d;order[i]=i;}
      order.sort(function(a,b){return pz[b]-pz[a];});
      ctx.fillStyle='#fafafa';ctx.fillRect(0,0,W,H);
      var cols=scene.colors;
      for(var k=0;k<n;k++){var i=order[k],t=f.t[i],rad=Math.max(1,sc*f.r[i]);
        ctx.beginPath();ctx.arc(px[i],py[i],rad,0,2*Math.PI);
        ctx.fillStyle=cols[t];ctx.fill();
        if(rad>2){ctx.strokeStyle='rgba(0,0,0,0.35)';ctx.lineWidth=0.5;ctx.stroke();}}
      if(info){info.textContent=f.label;}
    }
    canvas.addEventListener('mousedown',function(e){drag=[e.clientX,e.clientY,yaw,pitch];});
    window.addEventListener('mouseup',function(){drag=null;});
    canvas.addEventListener('mousemove',function(e){if(drag){yaw=drag[2]+(e.clientX-drag[0])*0.01;
      pitch=Math.max(-1.5,Math.min(1.5,drag[3]+(e.clientY-drag[1])*0.01));draw();}});
    canvas.addEventListener('wheel',function(e){e.preventDefault();zoom*=e.deltaY<0?1.15:1/1.15;draw();},{passive:false});
    var sel=canvas.parentNode.querySelector('select');
    if(sel){sel.onchange=function(){frame=+sel.value;draw();};}
    draw();
  }
  try{
    var divs=document.querySelectorAll('.fig');for(var i=0;i<divs.length;i++){zoomable(divs[i]);}
    var data=JSON.parse(document.getElementById('scenes').textContent);
    var cans=document.querySelectorAll('canvas.view');
    for(var j=0;j<cans.length;j++){Scene(cans[j],data[+cans[j].getAttribute('data-scene')]);}
    if(!document.body.hasAttribute('data-status')){document.body.setAttribute('data-status','ok');}
  }catch(e){fail(e.message);}
})();
"""


def _b64_png(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def arch_grains(x: FloatArray, r_f: float, cell: float = 0.5, z_max: float | None = None) -> NDArray[np.bool_]:
    """A heuristic arch of a jammed hopper: over the aperture (grain centres within r_f of the
    axis, below ``z_max``, default 3 r_f), in each column of ``cell`` x ``cell`` the lowest
    grain. For a jammed hopper these grains form the dome that holds the packing."""
    z_max = 3.0 * r_f if z_max is None else z_max
    rho = np.hypot(x[:, 0], x[:, 1])
    cand = np.nonzero((rho < r_f) & (x[:, 2] > -0.5) & (x[:, 2] < z_max))[0]
    out = np.zeros(x.shape[0], dtype=bool)
    if cand.size == 0:
        return out
    keys = np.floor(x[cand, :2] / cell).astype(np.int64)
    best: dict[tuple[int, int], int] = {}
    for k, i in zip(map(tuple, keys), cand, strict=True):
        j = best.get(k)
        if j is None or x[i, 2] < x[j, 2]:
            best[k] = int(i)
    out[list(best.values())] = True
    return out


def _frame(x: FloatArray, radius: FloatArray, tag: NDArray[Any], label: str) -> dict[str, Any]:
    return {
        "x": [round(float(v), 2) for v in np.asarray(x, dtype=np.float64).ravel()],
        "r": [round(float(v), 3) for v in np.asarray(radius, dtype=np.float64)],
        "t": [int(v) for v in np.asarray(tag)],
        "label": label,
    }


def scenes(out: Path, plan: Any) -> list[dict[str, Any]]:
    """The 3-D scenes of the report: the tracer band (the ``tracers`` measurement of
    :func:`~hopperflow.report.study.tracer_folder`) and the jammed state of the first jam run
    that jammed (its last checkpoint)."""
    res: list[dict[str, Any]] = []
    sc = plan.scenario("stiff")
    height = float(sc.geometry.height)
    from hopperflow.report.study import tracer_folder

    folder = tracer_folder(out, plan)
    tr = folder / "measure" / "tracers.npz"
    if tr.exists():
        with np.load(tr, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        if "x_all" in d and d["x"].shape[0] > 0:
            x_all = np.asarray(d["x_all"], dtype=np.float64)
            tag = np.zeros(x_all.shape[0], dtype=np.int64)
            # x_all is in id order; the tracers' ids are the grains' ids (from 1 when made so)
            ids = np.asarray(d["ids"], dtype=np.int64)
            rad = np.full(x_all.shape[0], 0.5)
            pos = _id_rows(folder, ids, x_all.shape[0])
            tag[pos] = 1
            frames = [_frame(x_all, rad, tag, f"t = {float(d['time'][0]):g} τ after the opening: all {x_all.shape[0]} grains, the tracer band in red")]
            for k in range(1, d["x"].shape[0]):
                xt = np.asarray(d["x"][k], dtype=np.float64)
                frames.append(_frame(xt, np.full(xt.shape[0], 0.5), np.ones(xt.shape[0], dtype=np.int64),
                                     f"t = {float(d['time'][k]):g} τ: the tracer band alone"))
            res.append({"title": f"Tracer band (Fig. 1), r_f = {plan.tracer_r_f:g} d", "frames": frames,
                        "center": [0.0, 0.0, 0.5 * float(np.max(x_all[:, 2]))], "extent": 1.15 * float(np.max(x_all[:, 2])),
                        "colors": ["rgba(150,150,150,0.55)", "#d62728", "#ff7f0e"]})
    from hopperflow.checkpoint import load_any

    for spec in plan.runs():
        if spec.group != "jam":
            continue
        f = out / spec.key
        done = f / "done.json"
        if not done.exists() or not json.loads(done.read_text()).get("flow", {}).get("jammed"):
            continue
        try:
            ck = load_any(f / "checkpoints")
        except Exception:
            continue
        s = ck.snapshot
        x = np.asarray(s["x"], dtype=np.float64).copy()
        x[:, 2] = np.mod(x[:, 2], height)
        x[x[:, 2] > height - 2.0, 2] -= height  # grains just through the aperture: below it
        keep = x[:, 2] < float(np.percentile(x[:, 2], 99)) + 1.0
        arch = arch_grains(x, spec.r_f)
        tag = np.where(arch, 2, 0)
        x, tag, rad = x[keep], tag[keep], np.asarray(s["radius"], dtype=np.float64)[keep]
        res.append({"title": f"Jammed hopper {spec.key}: the arch (lowest grain of each 0.5 d column over the aperture) in orange",
                    "frames": [_frame(x, rad, tag, f"{spec.key}, t = {float(s['time']):.1f} τ, {int(arch.sum())} grains in the arch")],
                    "center": [0.0, 0.0, 0.5 * float(np.max(x[:, 2]))], "extent": 1.15 * float(np.max(x[:, 2])),
                    "colors": ["rgba(150,150,150,0.5)", "#d62728", "#ff7f0e"]})
        break
    return res


def _id_rows(folder: Path, ids: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Rows (id order) of grains with ``ids``: the grain ids of a run are 1..N (a pour numbers
    them so), else they are looked up in the run's last checkpoint."""
    if ids.size and ids.min() >= 1 and ids.max() <= n:
        try:
            from hopperflow.checkpoint import load_any

            all_ids = np.asarray(load_any(folder / "checkpoints").snapshot["id"], dtype=np.int64)
            return np.searchsorted(np.sort(all_ids), ids)
        except Exception:
            return ids - 1
    return np.zeros(0, dtype=np.int64)


def write_html(
    out: str | Path,
    plan: Any,
    findings: Sequence[Any],
    notes: Sequence[str] = (),
    extra_scenes: Sequence[dict[str, Any]] | None = None,
) -> Path:
    """Write ``out/report.html`` (see the module doc); returns its path."""
    outp = Path(out)
    e = html.escape
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>hopperflow reproduction ({e(str(plan.scale))})</title><style>{_CSS}</style></head><body>",
        "<h1>Reproduction of Landry &amp; Grest, “Jamming in granular hopper flow”</h1>",
        f"<p>Scale: <b>{e(str(plan.scale))}</b>. Generated by <code>hopperflow reproduce</code>; the same content as"
        " <code>report.md</code>, with zoomable figures and 3-D views. Self-contained: it needs no network.</p>",
    ]
    if notes:
        parts.append("<p>Differences from the paper at this scale:</p><ul>" + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ul>")
    parts.append("<h2>Findings</h2><table><tr><th>finding</th><th>paper</th><th>this run</th><th>verdict</th></tr>")
    for f in findings:
        parts.append(f"<tr><td>{e(f.name)}</td><td>{e(f.paper)}</td><td>{e(f.found)}</td><td class='verdict'>{e(f.verdict)}</td></tr>")
    parts.append("</table>")
    sc_list = scenes(outp, plan) if extra_scenes is None else list(extra_scenes)
    if sc_list:
        parts.append("<h2>Snapshots in 3-D</h2><p>Drag to turn, wheel to zoom.</p>")
        for k, s in enumerate(sc_list):
            opts = "".join(f"<option value='{i}'>{e(fr['label'])}</option>" for i, fr in enumerate(s["frames"]))
            sel = f"<select>{opts}</select>" if len(s["frames"]) > 1 else ""
            parts.append(f"<div class='scene'><h3>{e(s['title'])}</h3>{sel}<div class='info'></div>"
                         f"<canvas class='view' data-scene='{k}' width='720' height='560'></canvas></div>")
    figs = sorted((outp / "figures").glob("*.png"))
    if figs:
        parts.append("<h2>Figures</h2><p>Wheel or +/- to zoom, drag to pan, double-click to fit.</p>")
        for p in figs:
            csv = outp / "data" / f"{p.stem}.csv"
            link = f" (data: <code>data/{e(csv.name)}</code>)" if csv.exists() else ""
            parts.append(f"<h3>{e(p.stem)}{link}</h3><div class='fig'><div class='tools'><button class='zin'>+</button>"
                         f"<button class='zout'>−</button><button class='zfit'>fit</button></div>"
                         f"<img alt='{e(p.stem)}' src='{_b64_png(p)}'></div>")
    payload = json.dumps(sc_list, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    parts.append(f"<script type='application/json' id='scenes'>{payload}</script>")
    parts.append(f"<script>{_JS}</script></body></html>")
    path = outp / "report.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
