"""The atlas page: one self-contained index.html (tables as HTML, plots drawn on canvases from the
data inline in the page) and atlas.json beside it with the same data.

The tables are written here so that they show before any script runs; the script draws the PCA
scatter and the gating-over-time small multiples from the inline JSON, one request in all. When the
plots have been painted the page sets `window.atlasPainted` (ms since navigation start), which
benchmarks/bench_atlas.py reads.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

EXPERT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                  "#bcbd22", "#17becf"]  # fmt: skip


def expert_colour(e: int) -> str:
    if e < len(EXPERT_COLOURS):
        return EXPERT_COLOURS[e]
    return f"hsl({(e * 137.508) % 360:.0f},60%,45%)"


def _num(v, fmt: str = ".3g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _pct(v) -> str:
    return "—" if v is None else f"{v:.0%}" if v >= 0.1 or v == 0 else f"{v:.1%}"


def _feature_head(atlas: dict, key: str) -> str:
    f = atlas["features"][key]
    return f"{html.escape(f['label'])} ({html.escape(f['unit'])})"


def _signature(d: dict, atlas: dict, n: int = 2) -> str:
    """The features whose mean on the expert's steps sits furthest from the library's, in std units;
    for an expert that is never the argmax, the features its weight follows most closely."""
    feats = atlas["features"]
    if not d["steps"]:
        corr = sorted(((k, v) for k, v in d["correlation"].items() if v is not None), key=lambda kv: -abs(kv[1]))[:n]
        follows = "; ".join(f"{html.escape(feats[k]['label'])} (r = {v:+.2f})" for k, v in corr)
        return "never the argmax" + (f"; its weight follows {follows}" if follows else "")
    z = d["feature_z"]
    ranked = sorted(((k, v) for k, v in z.items() if v is not None), key=lambda kv: -abs(kv[1]))[:n]
    parts = [f"{'higher' if v > 0 else 'lower'} {html.escape(feats[k]['label'])} ({v:+.2f} σ)"
             for k, v in ranked if abs(v) >= 0.05]  # fmt: skip
    return "; ".join(parts) or "nothing: its steps look like the library's"


def _swatch(e: int) -> str:
    return f"<span class='sw' style='background:{expert_colour(e)}'></span>expert {e}"


def _dominance_table(atlas: dict) -> str:
    feats = list(atlas["features"])
    head = "".join(f"<th>{_feature_head(atlas, f)}</th>" for f in feats)
    lib = atlas["library_feature_mean"]
    rows = [
        "<table class='num'><thead><tr><th>expert</th><th>argmax share (steps)</th><th>mean weight</th>"
        f"<th>weight when argmax</th>{head}<th>stands out by</th><th>clips it dominates most</th>"
        "<th>clips where it weighs most (mean weight)</th></tr></thead><tbody>",
        "<tr class='lib'><td>library</td><td>—</td><td>—</td><td>—</td>"
        + "".join(f"<td>{_num(lib[f])}</td>" for f in feats)
        + "<td>mean over all steps</td><td></td><td></td></tr>",
    ]
    for d in atlas["dominance"]:
        clips = ", ".join(
            f"<a href='{html.escape(c['link'])}'>{html.escape(c['clip'])}</a> {_pct(c['share'])}"
            for c in d["top_clips"]
        )
        heavy = ", ".join(
            f"<a href='{html.escape(c['link'])}'>{html.escape(c['clip'])}</a> {_num(c['mean_weight'], '.2f')}"
            for c in d["top_weight_clips"]
        )
        rows.append(
            f"<tr><td>{_swatch(d['expert'])}</td><td>{_pct(d['share'])} ({d['steps']})</td>"
            f"<td>{_num(d['mean_weight'])}</td><td>{_num(d['weight_when_dominant'])}</td>"
            + "".join(f"<td>{_num(d['feature_means'][f])}</td>" for f in feats)
            + f"<td class='txt'>{_signature(d, atlas)}</td><td class='txt'>{clips or '—'}</td>"
            f"<td class='txt'>{heavy}</td></tr>"
        )
    rows.append("</tbody></table>")
    corr = [
        "<table class='num'><thead><tr><th>expert</th>" + head + "</tr></thead><tbody>",
        *(
            f"<tr><td>{_swatch(d['expert'])}</td>"
            + "".join(f"<td>{_num(d['correlation'][f], '+.2f')}</td>" for f in feats)
            + "</tr>"
            for d in atlas["dominance"]
        ),
        "</tbody></table>",
    ]
    return (
        "\n".join(rows)
        + "\n<h3>Correlation of each expert's weight with the motion features (all steps)</h3>\n"
        + "\n".join(corr)
    )


def _heat_cell(w: float, peak: dict, hi: float) -> str:
    a = 0.0 if hi <= 0 else max(0.0, min(1.0, w / hi))
    r, g, b = (round(255 + (c - 255) * a) for c in (8, 69, 148))
    ink = "#fff" if a > 0.55 else "#111"
    mark = "" if peak["dominant"] else " title-never"
    title = (f"peak at t = {peak['t']:.2f} s, weight {peak['weight']:.3f}" if peak["dominant"]
             else f"never the argmax here; its highest weight {peak['weight']:.3f} at t = {peak['t']:.2f} s")  # fmt: skip
    return (f"<td style='background:rgb({r},{g},{b})' data-v='{w:.6f}'><a class='cell{mark}' style='color:{ink}' "
            f"href='{html.escape(peak['link'])}' title='{html.escape(title)}'>{w:.3f}</a></td>")  # fmt: skip


def _heat_table(atlas: dict) -> str:
    k = atlas["experts"]
    hi = max((max(c["gating_mean"]) for c in atlas["clips"]), default=1.0)
    head = "".join(f"<th data-sort='{e}' class='sort'>{_swatch(e)}</th>" for e in range(k))
    rows = [
        "<table id='heatmap' class='num'><thead><tr><th data-sort='name' class='sort'>clip</th>" + head
        + "<th data-sort='dom' class='sort'>dominant (argmax share)</th><th data-sort='steps' class='sort'>steps</th>"
        "<th>run</th></tr></thead><tbody>"
    ]  # fmt: skip
    for i, c in enumerate(atlas["clips"]):
        dom = c["dominant"]
        status = "completed" if c["success"] else f"fell at {c['completion']:.0%}: {html.escape(c['reason'])}"
        rows.append(
            f"<tr data-i='{i}' data-name='{html.escape(c['name'])}' data-steps='{c['steps']}' data-dom='{dom}'>"
            f"<td class='txt'>{html.escape(c['name'])}</td>"
            + "".join(_heat_cell(w, p, hi) for w, p in zip(c["gating_mean"], c["peaks"]))
            + f"<td>{_swatch(dom)} {_pct(c['gating_top_share'][dom])}</td><td>{c['steps']}</td>"
            f"<td class='txt{'' if c['success'] else ' fail'}'>{status}</td></tr>"
        )
    rows.append("</tbody></table>")
    return "\n".join(rows)


CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1300px;padding:0 1em;color:#111}
h1{font-size:1.5em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}h3{font-size:1.05em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 7px;font-size:13px}
th{background:#f2f2f2;font-weight:600}table.num td{text-align:right}td.txt{text-align:left}
tr.lib td{color:#555;font-style:italic}.fail{color:#b00}th.sort{cursor:pointer}th.sort:hover{background:#e4e4e4}
.sw{display:inline-block;width:.8em;height:.8em;margin-right:.3em;vertical-align:-1px;border-radius:2px}
a.cell{text-decoration:none;display:block}a.title-never{font-style:italic;opacity:.75}
.row{display:flex;gap:1.2em;flex-wrap:wrap;align-items:flex-start}
#legend{max-width:420px;max-height:440px;overflow:auto;font-size:12px}#legend div{white-space:nowrap}
#multiples{display:grid;grid-template-columns:repeat(auto-fill,minmax(300px,1fr));gap:.6em 1em}
#multiples figure{margin:0}#multiples figcaption{font-size:12px;white-space:nowrap;overflow:hidden;text-overflow:ellipsis}
canvas{display:block;cursor:crosshair}#hover{min-height:1.5em;font-size:13px;color:#333}
.note{color:#555;max-width:75em}code{background:#f4f4f4;padding:0 .25em}
"""

SCRIPT = r"""
(function(){
const A = JSON.parse(document.getElementById('atlas-data').textContent);
const K = A.experts, PAL = %PALETTE%;
const ecol = e => e < PAL.length ? PAL[e] : `hsl(${(e*137.508)%360},60%,45%)`;
const ccol = i => `hsl(${(i*137.508)%360},65%,45%)`;
const VIR = [[68,1,84],[59,82,139],[33,145,140],[94,201,98],[253,231,37]];
function vir(x){ if(!(x>=0)) x=0; if(x>1) x=1; const s=x*(VIR.length-1), i=Math.min(VIR.length-2,Math.floor(s)), f=s-i;
  const c=VIR[i].map((v,j)=>Math.round(v+(VIR[i+1][j]-v)*f)); return `rgb(${c[0]},${c[1]},${c[2]})`; }
const BINS=[...Array(64).keys()].map(i=>vir((i+0.5)/64));
function link(clip, t){ const u=A.playground_url; return `${u}${u.includes('?')?'&':'?'}motion=${encodeURIComponent(clip)}&t=${t.toFixed(2)}`; }
function setup(cv, w, h){ const r=window.devicePixelRatio||1; cv.width=Math.round(w*r); cv.height=Math.round(h*r);
  cv.style.width=w+'px'; cv.style.height=h+'px'; const c=cv.getContext('2d'); c.setTransform(r,0,0,r,0,0); return c; }

// --- PCA scatter: every kept step of every clip ----------------------------------------------
const P = []; // [x, y, clip, point]
A.clips.forEach((c, ci) => { const s=c.series; for (let j=0;j<s.t.length;j++) P.push([s.pca[0][j], s.pca[1][j], ci, j]); });
const W=560, H=440, M=34;
const cv = document.getElementById('pca'), ctx = setup(cv, W, H);
let xs=P.map(p=>p[0]), ys=P.map(p=>p[1]);
const verts=[]; for (let e=0;e<K;e++){ let x=0,y=0; for(let j=0;j<K;j++){ const d=(j===e?1:0)-A.pca.mean[j];
  x+=d*A.pca.components[0][j]; y+=d*A.pca.components[1][j]; } verts.push([x,y]); }
// Axes fit the steps (with 0, the mean, in view); the experts' directions are drawn as arrows from the mean.
let x0=Math.min(0,...xs), x1=Math.max(0,...xs), y0=Math.min(0,...ys), y1=Math.max(0,...ys);
const padx=(x1-x0)*0.04||0.01, pady=(y1-y0)*0.04||0.01; x0-=padx; x1+=padx; y0-=pady; y1+=pady;
const vmax=Math.max(...verts.map(v=>Math.hypot(v[0],v[1])))||1, vs=0.4*Math.min(x1-x0,y1-y0)/vmax;
const sx=x=>M+(x-x0)/((x1-x0)||1)*(W-2*M), sy=y=>H-M-(y-y0)/((y1-y0)||1)*(H-2*M);
const sel=document.getElementById('colour');
function feat(p, key){ return A.clips[p[2]].series[key][p[3]]; }
function domOf(p){ const g=A.clips[p[2]].series.gating; let b=0; for(let e=1;e<K;e++) if(g[e][p[3]]>g[b][p[3]]) b=e; return b; }
function drawPca(){
  const mode=sel.value; ctx.clearRect(0,0,W,H); ctx.strokeStyle='#bbb'; ctx.strokeRect(M,M,W-2*M,H-2*M);
  ctx.fillStyle='#333'; ctx.font='12px sans-serif';
  ctx.fillText(`PC1 (${(A.pca.explained[0]*100).toFixed(1)} % of variance)`, W/2-70, H-10);
  ctx.save(); ctx.translate(12,H/2+60); ctx.rotate(-Math.PI/2); ctx.fillText(`PC2 (${(A.pca.explained[1]*100).toFixed(1)} %)`,0,0); ctx.restore();
  let lo=Infinity, hi=-Infinity; const leg=document.getElementById('legend'); let lh='';
  if (A.features[mode]) { for (const p of P){ const v=feat(p,mode); if(v!==null){ if(v<lo) lo=v; if(v>hi) hi=v; } } }
  // One path per colour (feature values in 64 bins): a few fills instead of one per point.
  const groups=new Map();
  for (const p of P){ let c;
    if (mode==='clip') c=ccol(p[2]); else if (mode==='expert') c=ecol(domOf(p));
    else { const v=feat(p,mode); c= v===null ? '#ccc' : BINS[Math.min(63, Math.floor((v-lo)/((hi-lo)||1)*64))]; }
    let g=groups.get(c); if(!g){ g=[]; groups.set(c,g); } g.push(p); }
  ctx.globalAlpha=0.7;
  for (const [c, ps] of groups){ ctx.fillStyle=c; ctx.beginPath();
    for (const p of ps) ctx.rect(sx(p[0])-1.5, sy(p[1])-1.5, 3, 3); ctx.fill(); }
  ctx.globalAlpha=1; ctx.font='bold 12px sans-serif';
  verts.forEach((v,e)=>{ const ax=sx(v[0]*vs), ay=sy(v[1]*vs); ctx.strokeStyle=ecol(e); ctx.lineWidth=2;
    ctx.beginPath(); ctx.moveTo(sx(0),sy(0)); ctx.lineTo(ax,ay); ctx.stroke(); ctx.fillStyle=ecol(e);
    ctx.beginPath(); ctx.arc(ax,ay,4,0,7); ctx.fill(); ctx.fillStyle='#111'; ctx.fillText('E'+e, ax+6, ay+4); });
  ctx.lineWidth=1;
  if (mode==='clip') lh=A.clips.map((c,i)=>`<div><span class="sw" style="background:${ccol(i)}"></span>${esc(c.name)}</div>`).join('');
  else if (mode==='expert') lh=[...Array(K).keys()].map(e=>`<div><span class="sw" style="background:${ecol(e)}"></span>expert ${e} is the argmax</div>`).join('');
  else { const f=A.features[mode]; lh=`<div>${esc(f.label)} (${esc(f.unit)})</div>`+[0,.25,.5,.75,1].map(q=>
    `<div><span class="sw" style="background:${vir(q)}"></span>${(lo+q*(hi-lo)).toFixed(3)}</div>`).join(''); }
  leg.innerHTML=lh;
}
function esc(s){ return String(s).replace(/[&<>"']/g, ch=>({'&':'&amp;','<':'&lt;','>':'&gt;','"':'&quot;',"'":'&#39;'}[ch])); }
function nearest(ev){ const r=cv.getBoundingClientRect(), mx=ev.clientX-r.left, my=ev.clientY-r.top; let best=null, bd=64;
  for (const p of P){ const dx=sx(p[0])-mx, dy=sy(p[1])-my, d=dx*dx+dy*dy; if(d<bd){ bd=d; best=p; } } return best; }
const hov=document.getElementById('hover');
cv.addEventListener('mousemove', ev=>{ const p=nearest(ev); if(!p){ hov.textContent=''; return; } const c=A.clips[p[2]], s=c.series;
  hov.textContent=`${c.name} at ${s.t[p[3]].toFixed(2)} s: `+[...Array(K).keys()].map(e=>`E${e} ${s.gating[e][p[3]].toFixed(2)}`).join(', ')+' (click to open in the playground)'; });
cv.addEventListener('click', ev=>{ const p=nearest(ev); if(p){ const c=A.clips[p[2]]; location.href=link(c.name, c.series.t[p[3]]); } });
sel.addEventListener('change', drawPca);

// --- gating over time: one small stacked plot per clip ---------------------------------------
const box=document.getElementById('multiples'), MW=300, MH=62, frag=document.createDocumentFragment(), todo=[];
A.clips.forEach((c, ci)=>{ const fig=document.createElement('figure'), cap=document.createElement('figcaption');
  const a=document.createElement('a'); a.href=link(c.name, 0); a.textContent=c.name; cap.appendChild(a);
  cap.appendChild(document.createTextNode(` · ${c.duration.toFixed(1)} s · mostly E${c.dominant}`+(c.success?'':' · fell')));
  const cvs=document.createElement('canvas'); cvs.title='click: open this moment in the playground';
  fig.appendChild(cap); fig.appendChild(cvs); frag.appendChild(fig); todo.push([cvs, c]); });
box.appendChild(frag);
function drawSmall(cvs, c){ const g=setup(cvs, MW, MH), s=c.series, n=s.t.length; if(!n) return;
  const t0=s.t[0], t1=s.t[n-1]||1; let top=1; for(let j=0;j<n;j++){ let z=0; for(let e=0;e<K;e++) z+=s.gating[e][j]; if(z>top) top=z; }
  const X=t=>(t-t0)/((t1-t0)||1)*MW, Y=v=>MH-v/top*MH, base=new Float64Array(n);
  for (let e=0;e<K;e++){ g.beginPath(); for(let j=0;j<n;j++) g.lineTo(X(s.t[j]), Y(base[j]+s.gating[e][j]));
    for(let j=n-1;j>=0;j--) g.lineTo(X(s.t[j]), Y(base[j])); g.closePath(); g.fillStyle=ecol(e); g.fill();
    for(let j=0;j<n;j++) base[j]+=s.gating[e][j]; }
  cvs.addEventListener('click', ev=>{ const r=cvs.getBoundingClientRect(); location.href=link(c.name, t0+(ev.clientX-r.left)/MW*(t1-t0)); }); }
for (const [cvs, c] of todo) drawSmall(cvs, c);
drawPca();

// --- heat-map sorting --------------------------------------------------------------------------
const tb=document.querySelector('#heatmap tbody'); let last=null;
document.querySelectorAll('#heatmap th.sort').forEach(th=>th.addEventListener('click', ()=>{ const k=th.dataset.sort;
  const rows=[...tb.rows]; const key=r=> k==='name'?r.dataset.name : k==='steps'?+r.dataset.steps : k==='dom'?+r.dataset.dom : -(+r.cells[1+(+k)].dataset.v);
  const dir = last===k ? -1 : 1; last = last===k ? null : k;
  rows.sort((a,b)=>{ const x=key(a), y=key(b); return (x<y?-1:x>y?1:0)*dir; }); rows.forEach(r=>tb.appendChild(r)); }));

requestAnimationFrame(()=>setTimeout(()=>{ window.atlasPainted=performance.now(); performance.mark('atlas-painted'); }, 0));
})();
"""


def render_page(atlas: dict) -> str:
    e = html.escape
    name = atlas["policy_name"]
    k = atlas["experts"]
    n = len(atlas["clips"])
    data = json.dumps(atlas, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    options = "".join(
        f"<option value='{f}'>{e(v['label'])}</option>" for f, v in atlas["features"].items()
    )  # fmt: skip
    not_run = ""
    if atlas["not_run"]:
        not_run = "<h2>Clips not in the atlas</h2><ul>" + "".join(
            f"<li>{e(b['clip'])}: {e(b['reason'])}</li>" for b in atlas["not_run"]
        ) + "</ul>"  # fmt: skip
    pg = e(atlas["playground_url"])
    return f"""<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width,initial-scale=1"><title>Expert atlas: {e(name)}</title>
<style>{CSS}</style></head><body>
<h1>Expert atlas: <code>{e(name)}</code></h1>
<p class="note">Policy <code>{e(atlas["policy"])}</code>, {k} experts, {n} clips, {atlas["steps"]} policy steps.
Every clip ran once in the sim-to-sim loop; each step kept the policy's gating weights and the motion
features of the robot and of its reference. Links open the playground (<code>{pg}</code>) at that clip and
second. Full data: <a href="atlas.json">atlas.json</a>.</p>
<p><a href="#experts">experts</a> · <a href="#heat">mean gating per clip</a> · <a href="#embed">PCA</a> ·
<a href="#time">gating over time</a></p>
<h2 id="experts">Which expert dominates which kind of motion</h2>
<p class="note">Over all steps of all clips: how often each expert has the largest weight, the motion features'
means on those steps (the library row: over all steps), which features stand out on them (the mean's
distance from the library's, in standard deviations), and the clips where it is the argmax most often
(share of the clip's steps; the link opens the moment it dominates most).</p>
{_dominance_table(atlas)}
<h2 id="heat">Mean gating per clip</h2>
<p class="note">Rows: clips; columns: experts; each cell the expert's weight averaged over the clip's steps
(darker: larger). A cell opens the playground at the step where that expert dominates the clip most (its
highest weight among the steps it is the argmax; italic: it never is, the link goes to its highest
weight). Click a column head to sort.</p>
{_heat_table(atlas)}
<h2 id="embed">PCA of the per-step gating vectors</h2>
<p class="note">Each dot is one policy step (evenly thinned for the page; the PCA used every step), placed by
the first two principal components of the gating vectors. The arrows E0…E{k - 1} point from the mean step
towards a step carried by that expert alone (scaled to fit). Colour by clip, by the argmax expert or by a motion feature; hover for the step, click to open it.</p>
<label>colour by <select id="colour"><option value="clip">clip</option><option value="expert">argmax expert</option>
{options}</select></label>
<div class="row"><canvas id="pca"></canvas><div id="legend"></div></div><div id="hover"></div>
<h2 id="time">Gating over time</h2>
<p class="note">One stacked plot per clip: the experts' weights (bottom to top E0…E{k - 1}) over the clip's time.
Click a plot to open that moment in the playground.</p>
<div id="multiples"></div>
{not_run}
<script type="application/json" id="atlas-data">{data}</script>
<script>{SCRIPT.replace("%PALETTE%", json.dumps(EXPERT_COLOURS))}</script>
</body></html>
"""


def write_atlas(out: Path, atlas: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "atlas.json").write_text(json.dumps(atlas, separators=(",", ":"), allow_nan=False))
    (out / "index.html").write_text(render_page(atlas))
