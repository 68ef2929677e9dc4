// Orientation pictures for the guided procedures: an inline SVG of the unit as a
// cube in the attitude the step asks for, its sensor axes drawn from the faces
// (x red, y green, z blue, as in every figure), the face that must point UP
// filled with the accent colour; on a rate table the cube sits on a turntable
// with the sense of rotation (seen from above) and the rate.
//
// Geometry follows docs/conventions.md §1: sensor frame x forward, y right, z down; the
// attitude is roll/pitch (Z-Y-X, yaw 0), so a vector of the sensor frame goes to
// NED by R = Ry(pitch) Rx(roll). The view is isometric from above the north-east,
// so at yaw 0 the nose (x) points to the lower right, y to the lower left and z down
// (a right-handed triad on the screen: x cross y = z).

const SVG_NS = "http://www.w3.org/2000/svg";
import { AXIS_COLORS as COLORS, DEG_TO_RAD as D2R } from "../constants.js";

/** Roll/pitch (deg) that put each six-face label up (core.sim.FACE_RP). */
export const FACE_ATTITUDE = {
  "+x": [0, 90], "-x": [0, -90], "+y": [-90, 0], "-y": [90, 0], "+z": [180, 0], "-z": [0, 0],
};

function el(tag, attrs = {}, text) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) if (v !== undefined && v !== null) e.setAttribute(k, String(v));
  if (text !== undefined) e.textContent = text;
  return e;
}

/** Sensor -> NED rotation for roll, pitch (deg), yaw 0 (Z-Y-X). */
function rotation(rollDeg, pitchDeg) {
  const r = rollDeg * D2R, p = pitchDeg * D2R;
  const cr = Math.cos(r), sr = Math.sin(r), cp = Math.cos(p), sp = Math.sin(p);
  return [
    [cp, sp * sr, sp * cr],
    [0, cr, -sr],
    [-sp, cp * sr, cp * cr],
  ];
}

function apply(m, v) {
  return [0, 1, 2].map((i) => m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2]);
}

// NED -> (north, east, up) -> isometric screen (x right, y down in SVG units). The camera
// sits above the north-east looking south-west, so its right hand is north-west: screen x
// grows with (north - east). (The other sign would draw a mirror image: a left-handed unit.)
function screen([n, e, d], scale, cx, cy) {
  const u = -d;
  const sx = (n - e) * Math.cos(Math.PI / 6);
  const sy = u - (n + e) * Math.sin(Math.PI / 6);
  return [cx + sx * scale, cy - sy * scale];
}

/**
 * The sensor axes of a unit at (roll, pitch) in screen coordinates (right, up, toward the
 * viewer), as this picture draws them: an orthographic view, so a right-handed triad stays
 * right-handed (det = +1; the e2e test checks it for every step's attitude).
 */
export function screenAxes(rollDeg, pitchDeg) {
  const R = rotation(rollDeg, pitchDeg);
  const view = (v) => {
    const [n, e, d] = apply(R, v);
    const u = -d;
    return [(n - e) / Math.SQRT2, (2 * u - n - e) / Math.sqrt(6), (n + e + u) / Math.sqrt(3)];
  };
  return { x: view([1, 0, 0]), y: view([0, 1, 0]), z: view([0, 0, 1]) };
}

// Toward the viewer, in NED (the camera sits at north-east-up).
const VIEW = [1, 1, -1].map((c) => c / Math.sqrt(3));
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

const FACES = [
  { label: "+x", n: [1, 0, 0] }, { label: "-x", n: [-1, 0, 0] },
  { label: "+y", n: [0, 1, 0] }, { label: "-y", n: [0, -1, 0] },
  { label: "+z", n: [0, 0, 1] }, { label: "-z", n: [0, 0, -1] },
];

function faceCorners(n) {
  // Two unit vectors spanning the face, then its corners at n +- a +- b.
  const i = n.findIndex((c) => c !== 0);
  const a = [0, 0, 0], b = [0, 0, 0];
  a[(i + 1) % 3] = 1;
  b[(i + 2) % 3] = 1;
  return [[1, 1], [1, -1], [-1, -1], [-1, 1]].map(([s, t]) => n.map((c, k) => c + s * a[k] + t * b[k]));
}

function arrow(g, from, to, color, { dashed = false, label, width = 3 } = {}) {
  const [x1, y1] = from, [x2, y2] = to;
  const ang = Math.atan2(y2 - y1, x2 - x1);
  const head = 11;
  g.append(el("line", { x1, y1, x2: x2 - Math.cos(ang) * head * 0.6, y2: y2 - Math.sin(ang) * head * 0.6,
    stroke: color, "stroke-width": width, "stroke-linecap": "round", "stroke-dasharray": dashed ? "5 5" : null,
    opacity: dashed ? 0.55 : 1 }));
  const p1 = [x2 - head * Math.cos(ang - 0.42), y2 - head * Math.sin(ang - 0.42)];
  const p2 = [x2 - head * Math.cos(ang + 0.42), y2 - head * Math.sin(ang + 0.42)];
  g.append(el("polygon", { points: `${x2},${y2} ${p1.join(",")} ${p2.join(",")}`, fill: color,
    opacity: dashed ? 0.55 : 1 }));
  if (label) {
    const lx = x2 + Math.cos(ang) * 14, ly = y2 + Math.sin(ang) * 14 + 5;
    g.append(el("text", { x: lx, y: ly, "text-anchor": "middle", "font-size": 17, "font-weight": 700, fill: color,
      opacity: dashed ? 0.6 : 1 }, label));
  }
}

/**
 * The cube in attitude (rollDeg, pitchDeg). `up` (e.g. "+x") names the face that
 * must point up (highlighted); on a table pass `table: {rpm, direction}`.
 */
function drawCube(svg, { rollDeg, pitchDeg, up, table, cx = 160, cy = 150, scale = 52 }) {
  const R = rotation(rollDeg, pitchDeg);
  const world = (v) => apply(R, v);
  const P = (v) => screen(world(v), scale, cx, cy);
  const behind = el("g"), faces = el("g"), front = el("g");
  svg.append(behind, faces, front);

  // Faces seen from the camera, far ones first (a convex body needs only culling).
  const visible = FACES.map((f) => ({ ...f, w: world(f.n) })).filter((f) => dot(f.w, VIEW) > 1e-6)
    .sort((a, b) => dot(a.w, VIEW) - dot(b.w, VIEW));
  for (const f of visible) {
    const isUp = f.w[2] < -0.9; // points up (NED down component -1)
    const wanted = up && f.label === up;
    const shade = 0.86 + 0.14 * dot(f.w, VIEW);
    const fill = wanted ? "#4a90d9" : isUp ? "#dbe6f3" : `rgb(${Math.round(226 * shade)},${Math.round(231 * shade)},${Math.round(237 * shade)})`;
    const pts = faceCorners(f.n).map(P).map((p) => p.join(",")).join(" ");
    faces.append(el("polygon", { points: pts, fill, stroke: "#334155", "stroke-width": 1.6, "stroke-linejoin": "round",
      "data-face": f.label, class: wanted ? "face-up" : null }));
    // The face's name at its centre; on side faces lifted clear of the axis arrow that leaves there.
    const c = P(f.n);
    const lift = wanted ? 6 : (isUp ? 6 : -22);
    faces.append(el("text", { x: c[0], y: c[1] + lift, "text-anchor": "middle", "font-size": wanted ? 19 : 14,
      "font-weight": wanted ? 800 : 600, fill: wanted ? "#ffffff" : "#475569" }, f.label));
  }
  // Sensor axes: from the face they leave through; hidden ones dashed, under the faces.
  for (const [name, v] of [["x", [1, 0, 0]], ["y", [0, 1, 0]], ["z", [0, 0, 1]]]) {
    const w = world(v);
    const seen = dot(w, VIEW) > -0.15;
    const start = P(v.map((c) => c * (seen ? 1.0 : 0.0)));
    const end = P(v.map((c) => c * 2.05));
    arrow(seen ? front : behind, start, end, COLORS[name], { dashed: !seen, label: name });
  }
  return { P, R };
}

function upArrow(svg, x, y, text) {
  const g = el("g", { class: "up-marker" });
  arrow(g, [x, y + 44], [x, y], "#0f172a", { width: 2.5 });
  g.append(el("text", { x, y: y + 62, "text-anchor": "middle", "font-size": 13, "font-weight": 700, fill: "#0f172a" },
    text));
  svg.append(g);
}

function base(title, height = 300) {
  const svg = el("svg", { viewBox: `0 0 320 ${height}`, role: "img", class: "orientation-svg" });
  svg.append(el("title", {}, title));
  return svg;
}

/** Six-face step: the cube with `face` up, resting on a surface. */
export function facePicture(face) {
  const [roll, pitch] = FACE_ATTITUDE[face] || [0, 0];
  const svg = base(`The unit with ${face} pointing up`);
  // The surface it rests on.
  svg.append(el("ellipse", { cx: 160, cy: 236, rx: 130, ry: 34, fill: "#eef2f6", stroke: "#cbd5e1" }));
  drawCube(svg, { rollDeg: roll, pitchDeg: pitch, up: face, cy: 160 });
  upArrow(svg, 290, 34, "UP");
  svg.dataset.face = face;
  return svg;
}

/** Rate-table step: the cube at (roll, pitch) on a turntable turning `direction` at `rpm`. */
export function tablePicture({ roll_deg: roll = 0, pitch_deg: pitch = 0, rpm, direction }) {
  const svg = base(`The unit rolled ${roll} deg, pitched ${pitch} deg on the table, ${rpm} rpm ${direction}`);
  const cx = 160, cy = 228, rx = 132, ry = 40;
  // Turntable: body, top, axis.
  svg.append(el("path", { d: `M ${cx - rx} ${cy} v 18 a ${rx} ${ry} 0 0 0 ${2 * rx} 0 v -18`, fill: "#cfd8e3",
    stroke: "#94a3b8" }));
  svg.append(el("ellipse", { cx, cy, rx, ry, fill: "#e7edf4", stroke: "#94a3b8", "stroke-width": 1.5 }));
  svg.append(el("line", { x1: cx, y1: cy, x2: cx, y2: 20, stroke: "#94a3b8", "stroke-dasharray": "4 5" }));
  // Sense of rotation seen from above: ccw = E -> N -> W (increasing theta with (N, E) = (sin, cos)).
  const sign = direction === "cw" ? -1 : 1;
  const pts = [];
  for (let k = 0; k <= 24; k += 1) {
    const th = sign * (-0.3 + (k / 24) * 2.2);
    const n = Math.sin(th), e = Math.cos(th);
    const sx = (n - e) * Math.cos(Math.PI / 6), sy = -(n + e) * Math.sin(Math.PI / 6);
    pts.push([cx + sx * rx * 0.82, cy - sy * ry * 1.6]);
  }
  const path = pts.map((p, i) => `${i ? "L" : "M"} ${p[0].toFixed(1)} ${p[1].toFixed(1)}`).join(" ");
  svg.append(el("path", { d: path, fill: "none", stroke: "#0f172a", "stroke-width": 3, "stroke-linecap": "round" }));
  const [a, b] = [pts[pts.length - 2], pts[pts.length - 1]];
  const ang = Math.atan2(b[1] - a[1], b[0] - a[0]);
  const h = 12;
  svg.append(el("polygon", { fill: "#0f172a", points: `${b[0]},${b[1]} ${b[0] - h * Math.cos(ang - 0.45)},${b[1] - h * Math.sin(ang - 0.45)} ${b[0] - h * Math.cos(ang + 0.45)},${b[1] - h * Math.sin(ang + 0.45)}` }));
  svg.append(el("text", { x: cx, y: cy + ry + 40, "text-anchor": "middle", "font-size": 22, "font-weight": 800,
    fill: "#0f172a" }, `${rpm} rpm ${direction === "cw" ? "\u21bb" : "\u21ba"}`));
  svg.append(el("text", { x: cx, y: cy + ry + 60, "text-anchor": "middle", "font-size": 14, "font-weight": 600,
    fill: "#334155" }, `${direction === "cw" ? "clockwise" : "counter-clockwise"}, seen from above`));
  drawCube(svg, { rollDeg: roll, pitchDeg: pitch, cy: cy - 78, scale: 40 });
  upArrow(svg, 292, 24, "UP");
  svg.setAttribute("viewBox", "0 0 320 335");
  return svg;
}
