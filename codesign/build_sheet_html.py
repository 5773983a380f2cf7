"""`build_sheet.html`: the build sheet as one self-contained page (inline SVG and CSS, nothing
fetched), readable on screen and printable.

The two views are orthographic projections of the build geometry at one common scale: the
top view seen from above, the front to the right and the truss's left up the page; the side
view seen from the truss's right-hand side, the front to the right and up up the page. Each view holds one SVG `line`
per beam (`data-beam`, `data-channel`), in its channel's colour, passive beams grey, drawn far
to near; the valve tubes are dashed paths from the board to each inlet joint. Joint numbers
sit in white boxes, beam numbers at the middle of their beam; numbers that fall on the same
spot of a view (mirror images in the side view, stacked beams in the top view) share one
label, and labels that would overlap are pushed apart.
"""

from __future__ import annotations

import math
from html import escape

import numpy as np

from codesign.build_sheet import BuildSheet, JointSheet, channel_color

VIEW_WIDTH = 860  # px of each view; both views share the scale this width gives
VIEW_MAX_HEIGHT = 900  # px; a tall truss is drawn smaller so that each view fits a screen
MARGIN = 36
FOOTER = 30  # px strip under each drawing for the direction arrows and the scale bar
FONT = 11  # px, beam numbers; joint numbers are bold at the same size
SVG_NS = "http://www.w3.org/2000/svg"

CSS = """
body { font: 13px/1.35 system-ui, sans-serif; margin: 16px; color: #111; }
h1 { font-size: 20px; margin: 0 0 4px; } h2 { font-size: 16px; margin: 18px 0 6px; }
.meta { color: #444; margin-bottom: 10px; }
.head { display: grid; grid-template-columns: auto minmax(0, 1fr); gap: 18px; }
.side { min-width: 0; } .side table { width: 100%; }
figure { margin: 0 0 10px; } figcaption { font-weight: 600; margin-bottom: 2px; }
svg { background: #fcfcfc; border: 1px solid #ccc; }
table { border-collapse: collapse; }
th, td { border: 1px solid #bbb; padding: 1px 6px; text-align: right; white-space: nowrap; }
th { background: #eee; } td.l, th.l { text-align: left; } td.w { white-space: normal; }
.key { white-space: nowrap; margin-right: 8px; display: inline-block; }
.sw { display: inline-block; width: 12px; height: 12px; border: 1px solid #555;
      vertical-align: -2px; margin-right: 4px; }
.cards { display: grid; grid-template-columns: repeat(auto-fill, minmax(430px, 1fr));
         gap: 10px; }
.card { border: 1px solid #999; padding: 4px 6px; break-inside: avoid; }
.card h3 { font-size: 14px; margin: 0 0 3px; }
.card table { font-size: 12px; width: 100%; }
.card .pos { font-weight: normal; color: #444; }
.cols { display: grid; grid-template-columns: repeat(auto-fill, minmax(400px, 1fr)); gap: 10px; }
.cols table { font-size: 12px; }
.note { color: #444; max-width: 60em; }
svg text { font-family: system-ui, sans-serif; paint-order: stroke; stroke: #fff;
           stroke-width: 3px; stroke-linejoin: round; }
@media print { body { margin: 0; } .card, figure, table { break-inside: avoid; } }
"""


def _swatch(channel: int) -> str:
    return f'<span class="sw" style="background:{channel_color(channel)}"></span>'


def _channel_cell(channel: int) -> str:
    return f"{_swatch(channel)}passive" if channel < 0 else f"{_swatch(channel)}{channel}"


def _fmt(x: float, digits: int = 0) -> str:
    return f"{x:.{digits}f}"


def _spread(
    pos: np.ndarray, half: np.ndarray, fixed: np.ndarray, reach: float = 22.0, iters: int = 60
) -> np.ndarray:
    """Push overlapping label boxes (centres `pos` (N, 2), half sizes `half` (N, 2)) apart
    along the axis of least overlap; `fixed` labels (joints) stay, the others move at most
    `reach` px from where they started."""
    start = pos.copy()
    p = pos.copy()
    n = len(p)
    tie = np.where(np.arange(n)[:, None] > np.arange(n)[None, :], 1.0, -1.0)
    share = np.where(fixed[None, :], 1.0, 0.5)  # against a fixed label, move the whole overlap
    for _ in range(iters):
        d = p[:, None, :] - p[None, :, :]
        over = half[:, None, :] + half[None, :, :] + 1.0 - np.abs(d)
        hit = (over > 0).all(axis=2)
        np.fill_diagonal(hit, False)
        if not hit.any():
            break
        axis = np.argmin(over, axis=2)
        push = np.zeros_like(p)
        for ax in (0, 1):
            sign = np.sign(d[..., ax])
            sign = np.where(sign == 0, tie, sign)
            push[:, ax] = ((hit & (axis == ax)) * sign * over[..., ax] * share).sum(axis=1)
        push[fixed] = 0.0
        p += push
        off = p - start
        norm = np.linalg.norm(off, axis=1, keepdims=True)
        p = np.where(norm > reach, start + off * (reach / np.maximum(norm, 1e-9)), p)
    return p


def _label_width(text: str, bold: bool = False) -> float:
    return len(text) * FONT * (0.62 if bold else 0.58) + 4.0


def _view(sheet: BuildSheet, kind: str, scale: float, lo: np.ndarray, size: np.ndarray) -> str:
    """One view as an SVG element: `kind` is "top" or "side"."""
    t = sheet.truss
    front = t.front
    left = np.cross([0.0, 0.0, 1.0], front)
    up = left if kind == "top" else np.array([0.0, 0.0, 1.0])
    depth = t.nodes[:, 2] if kind == "top" else -(t.nodes @ left)  # larger = nearer the viewer

    def xy(p: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(p)
        u, v = p @ front, p @ up
        return np.stack([MARGIN + (u - lo[0]) * scale, MARGIN + (lo[1] + size[1] - v) * scale], 1)

    hi_v = lo[1] + size[1]
    width = int(np.ceil(2 * MARGIN + size[0] * scale))
    height = int(np.ceil(2 * MARGIN + size[1] * scale + FOOTER))
    ch = np.asarray(sheet.channel_map.channels)
    pts = xy(t.nodes)
    out = [
        f'<svg xmlns="{SVG_NS}" class="view" data-view="{kind}" width="{width}" '
        f'height="{height}" viewBox="0 0 {width} {height}">'
    ]
    if kind == "side":  # the ground
        gy = MARGIN + (hi_v - 0.0) * scale
        out.append(
            f'<path d="M{MARGIN / 2:.1f},{gy:.1f} H{width - MARGIN / 2:.1f}" '
            'stroke="#8a7" stroke-width="2"/>'
        )
    board = xy(sheet.board)[0]
    for v in sheet.valves:
        if v.inlet_joint is not None:
            a = pts[v.inlet_joint]
            out.append(
                f'<path d="M{board[0]:.1f},{board[1]:.1f} L{a[0]:.1f},{a[1]:.1f}" '
                f'stroke="{channel_color(v.channel)}" stroke-width="1.5" '
                'stroke-dasharray="5 3" fill="none" opacity="0.9"/>'
            )
    beam_depth = depth[t.beams].mean(axis=1)
    for k in np.argsort(beam_depth, kind="stable"):
        a, b = pts[t.beams[k, 0]], pts[t.beams[k, 1]]
        passive = bool(t.passive[k])
        w = 2.0 if passive else 3.2
        out.append(
            f'<line data-beam="{k}" data-channel="{ch[k]}" x1="{a[0]:.1f}" '
            f'y1="{a[1]:.1f}" x2="{b[0]:.1f}" y2="{b[1]:.1f}" '
            f'stroke="{channel_color(int(ch[k]))}" stroke-width="{w}" '
            'stroke-linecap="round"/>'
        )
    # Labels: joint numbers stay where they are, beam numbers sit at their midpoints; one
    # label per spot, moved apart where they would overlap.
    labels: list[tuple[str, str]] = []  # (kind, text)
    centres = []
    for spot, members in _by_spot(pts, range(t.n_nodes)).items():
        labels.append(("joint", "/".join(map(str, members))))
        centres.append(spot)
    board = xy(sheet.board)[0]
    mids = (pts[t.beams[:, 0]] + pts[t.beams[:, 1]]) / 2
    for spot, members in _by_spot(mids, range(t.n_beams)).items():
        labels.append(("beam", "/".join(map(str, members))))
        centres.append(spot)
    fixed = np.array([what != "beam" for what, _ in labels])
    half = np.array(
        [[_label_width(text, what != "beam") / 2, FONT * 0.62] for what, text in labels]
    )
    placed = _spread(np.array(centres, dtype=np.float64), half, fixed)
    bx, by = board
    out.append(
        f'<rect x="{bx - 12:.1f}" y="{by - 12:.1f}" width="24" height="24" fill="none" '
        'stroke="#222" stroke-width="2.5"/>'
    )
    for (what, text), (x, y), (hw, hh) in zip(labels, placed, half, strict=True):
        base = f'x="{x:.1f}" y="{y + FONT * 0.36:.1f}" font-size="{FONT}" text-anchor="middle"'
        if what == "joint":
            out.append(
                f'<rect x="{x - hw:.1f}" y="{y - hh:.1f}" width="{2 * hw:.1f}" '
                f'height="{2 * hh:.1f}" rx="3" fill="#fff" stroke="#222" stroke-width="1"/>'
                f'<text {base} font-weight="700" stroke-width="0">{text}</text>'
            )
        else:
            out.append(f'<text {base} fill="#333">{text}</text>')
    out.append(_axes(kind, width, height, scale))
    out.append("</svg>")
    return "".join(out)


def _by_spot(pts: np.ndarray, items, within: float = 3.0) -> dict[tuple[float, float], list[int]]:
    """Items grouped by their point in the view: an item joins the first spot closer than
    `within` px, else starts a spot of its own."""
    groups: dict[tuple[float, float], list[int]] = {}
    for i in items:
        p = (float(pts[i, 0]), float(pts[i, 1]))
        spot = next((s for s in groups if math.dist(s, p) < within), p)
        groups.setdefault(spot, []).append(i)
    return groups


def _axes(kind: str, width: int, height: int, scale: float) -> str:
    """Direction arrows in the bottom-left corner and a 100 mm scale bar in the bottom-right
    one (paths, so that the view's only lines are beams)."""
    x0, y0 = 14.0, height - 10.0
    up = "left" if kind == "top" else "up"
    w = 0.1 * scale
    x1 = width - 14.0 - w
    return (
        f'<path d="M{x0},{y0} h30 m-5,-4 l5,4 l-5,4 M{x0},{y0} v-22 m-4,5 l4,-5 l4,5" '
        'stroke="#555" stroke-width="1.3" fill="none"/>'
        f'<text x="{x0 + 34}" y="{y0 + 4}" font-size="10" fill="#555">front</text>'
        f'<text x="{x0 + 8}" y="{y0 - 14}" font-size="10" fill="#555">{up}</text>'
        f'<path d="M{x1:.1f},{y0 - 4} h{w:.1f} M{x1:.1f},{y0 - 9} v10 M{x1 + w:.1f},{y0 - 9} '
        'v10" stroke="#333" stroke-width="1.5" fill="none"/>'
        f'<text x="{x1 + w / 2:.1f}" y="{y0 - 12}" font-size="10" fill="#333" '
        'text-anchor="middle">100 mm</text>'
    )


def _views(sheet: BuildSheet) -> tuple[str, str]:
    t = sheet.truss
    front = t.front
    left = np.cross([0.0, 0.0, 1.0], front)
    pts = np.vstack([t.nodes, sheet.board])
    u = pts @ front
    top_v, side_v = pts @ left, pts[:, 2]
    span_u = max(np.ptp(u), 1e-6)
    spans = [max(np.ptp(top_v), 1e-6), max(np.ptp(side_v), 1e-6)]
    scale = min((VIEW_WIDTH - 2 * MARGIN) / span_u, (VIEW_MAX_HEIGHT - 2 * MARGIN) / max(spans))
    top = _view(sheet, "top", scale, np.array([u.min(), top_v.min()]), np.array([span_u, spans[0]]))
    side = _view(
        sheet,
        "side",
        scale,
        np.array([u.min(), min(side_v.min(), 0.0)]),
        np.array([span_u, max(side_v.max(), 0.0) - min(side_v.min(), 0.0)]),
    )
    return top, side


def _wiring_table(sheet: BuildSheet) -> str:
    rows = []
    for v in sheet.valves:
        inlet = "unused" if v.inlet_joint is None else str(v.inlet_joint)
        tube = "" if v.tube_m is None else _fmt(v.tube_m * 1000.0)
        rows.append(
            f'<tr data-channel="{v.channel}"><td class="l">{_channel_cell(v.channel)}</td>'
            f"<td>{v.uno_pin}</td><td>{v.avr_pin}</td><td>{v.beams}</td>"
            f"<td>{inlet}</td><td>{tube}</td></tr>"
        )
    return (
        '<table class="wiring"><tr><th class="l">channel</th><th>Uno pin</th><th>AVR</th>'
        "<th>beams</th><th>inlet joint</th><th>tube mm</th></tr>" + "".join(rows) + "</table>"
    )


def _parts_table(sheet: BuildSheet) -> str:
    rows = "".join(
        f'<tr><td class="l">{escape(p.part)}</td><td class="l w">{escape(p.description)}</td>'
        f"<td>{p.quantity:g} {p.unit}</td></tr>"
        for p in sheet.parts
    )
    return (
        '<table class="parts"><tr><th class="l">part</th><th class="l">kind</th>'
        f"<th>quantity</th></tr>{rows}</table>"
    )


def _port_list(ports: list[int]) -> str:
    """Port numbers with runs of three or more written as ranges: 1-3, 5, 7-10."""
    out, i = [], 0
    while i < len(ports):
        j = i
        while j + 1 < len(ports) and ports[j + 1] == ports[j] + 1:
            j += 1
        if j - i >= 2:
            out.append(f"{ports[i]}\u2013{ports[j]}")
        else:
            out.extend(str(p) for p in ports[i : j + 1])
        i = j + 1
    return ", ".join(out)


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'s' * (n != 1)}"


def _joint_card(sheet: BuildSheet, js: JointSheet) -> str:
    path_of = {n: p for p in js.paths for n in p.ports}
    rows = []
    for port in js.ports:
        path = path_of.get(port.number)
        if path is None:
            air = "no air"
        elif path.sealed:
            air = "sealed"
        else:
            others = [n for n in path.ports if n != port.number]
            parts = [_port_list(others)] if others else []
            if path.inlet:
                parts.append(f"tube {sheet.valves[path.channel].uno_pin}")
            air = "with " + ", ".join(parts)
        rows.append(
            f'<tr data-joint="{js.index}" data-port="{port.number}" '
            f'data-beam="{port.beam}" data-channel="{port.channel}">'
            f"<td>{port.number}</td><td>{port.beam}</td><td>{port.other}</td>"
            f'<td class="l">{_channel_cell(port.channel)}</td>'
            f"<td>{port.azimuth_deg:.1f}</td><td>{port.elevation_deg:.1f}</td>"
            f'<td class="l w">{air}</td></tr>'
        )
    x, y, z = (c * 1000.0 for c in js.position)
    groups = f", {escape(' '.join(js.groups))}" if js.groups else ""
    inlet = "".join(f"; tube inlet of channel {c} ({sheet.valves[c].uno_pin})" for c in js.inlets)
    counts = f"{_plural(len(js.ports), 'port')}, {_plural(len(js.paths), 'channel')}"
    return (
        f'<div class="card" data-joint="{js.index}"><h3>Joint {js.index} '
        f'<span class="pos">({x:.0f}, {y:.0f}, {z:.0f}) mm{groups}; {counts}{inlet}</span></h3>'
        '<table><tr><th>port</th><th>beam</th><th>to joint</th><th class="l">channel</th>'
        '<th>az°</th><th>el°</th><th class="l">joined inside</th></tr>'
        + "".join(rows)
        + "</table></div>"
    )


def _beam_tables(sheet: BuildSheet) -> str:
    t, cmap = sheet.truss, sheet.channel_map
    con = cmap.contraction
    head = (
        '<tr><th>beam</th><th>ends, joint:port</th><th class="l">channel</th>'
        "<th>built mm</th><th>extended mm</th>"
        + ("<th>setting</th>" if con is not None else "")
        + "</tr>"
    )
    rows = []
    for k, (a, b) in enumerate(t.beams.tolist()):
        ext = t.build_lengths[k] if t.passive[k] else t.actuator.extended_length_m
        setting = "" if con is None else f"<td>{'' if t.passive[k] else int(con[k])}</td>"
        rows.append(
            f'<tr data-beam="{k}"><td>{k}</td><td>{a}:{sheet.beam_ports[k, 0]} \u2013 '
            f"{b}:{sheet.beam_ports[k, 1]}</td>"
            f'<td class="l">{_channel_cell(int(cmap.channels[k]))}</td>'
            f"<td>{t.build_lengths[k] * 1000:.1f}</td><td>{ext * 1000:.1f}</td>"
            f"{setting}</tr>"
        )
    per = -(-len(rows) // 3)
    chunks = [rows[i : i + per] for i in range(0, len(rows), per)]
    return (
        '<div class="cols">'
        + "".join(f"<table>{head}{''.join(c)}</table>" for c in chunks)
        + "</div>"
    )


def render_html(sheet: BuildSheet, source: str = "") -> str:
    """The whole build sheet page."""
    t, cmap = sheet.truss, sheet.channel_map
    top, side = _views(sheet)
    n_active = int((~t.passive).sum())
    bx, by, bz = (c * 1000.0 for c in sheet.board)
    legend = (
        " ".join(
            f'<span class="key">{_swatch(v.channel)}channel {v.channel} ({v.uno_pin})</span>'
            for v in sheet.valves
        )
        + f' <span class="key">{_swatch(-1)}passive</span>'
    )
    src = f" from {escape(source)}" if source else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>Build sheet: {escape(t.name)}</title><style>{CSS}</style></head><body>
<h1>Build sheet: {escape(t.name)}</h1>
<div class="meta">{t.n_nodes} joints, {t.n_beams} beams ({n_active} active, {t.n_beams - n_active}
passive), {t.n_channels} channels; truss hash {t.hash}, channel map hash {cmap.hash}{src}.
Build geometry (every beam vented), millimetres; the valve board at ({bx:.0f}, {by:.0f},
{bz:.0f}) mm.</div>
<div class="head"><div>
<figure><figcaption>Top view (from above, front to the right)</figcaption>{top}</figure>
<figure><figcaption>Side view (from the right-hand side, front to the right)</figcaption>{side}
</figure></div>
<div class="side">
<h2 style="margin-top:0">Channels</h2><div>{legend}</div>
<p class="note">Boxed numbers are joints, plain numbers beams; numbers joined by "/" fall on
the same spot of the view. Dashed lines are the valve tubes from the board to each channel's
inlet joint, the black square the valve board.</p>
<h2>Valve wiring</h2>{_wiring_table(sheet)}
<p class="note">Channel c's valve is switched by Uno pin D(2+c) through a low-side MOSFET
(firmware/README.md, Wiring). Its tube enters the channel at the inlet joint, the joint of
that channel nearest the board; the tube length is the straight distance from the board.</p>
<h2>Parts</h2>{_parts_table(sheet)}
<h2>Port order</h2>
<p class="note">A joint's ports are numbered around it by the azimuth of the beam seen from
the joint (az, counterclockwise from the front seen from above: 0° front, 90° left, 180°
back, 270° right), then by elevation (el, lowest first). "joined inside" lists the ports one
air passage inside the printed joint connects (one channel each, channels kept apart);
"sealed" is a channel's only socket at that joint, "no air" a passive beam.</p>
</div></div>
<h2>Joints</h2><div class="cards">{"".join(_joint_card(sheet, js) for js in sheet.joints)}</div>
<h2>Beams</h2>{_beam_tables(sheet)}
</body></html>
"""
