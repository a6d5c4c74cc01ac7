// vswarm review: one queued frame at a time, worst first; every answer saved at once.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const canvas = document.getElementById("canvas");
const ctx = canvas.getContext("2d");
const HANDLE = 8; // px on screen: how near a corner a press grabs it

let queue = [];
let current = 0;
let image = new Image();
let boxes = []; // the boxes shown, in image pixels [x1, y1, x2, y2]
let drag = null; // {box, corner} or {drawing: true, start, add}
let mode = null; // "draw" (the box anew) or "add" (a missed drone)
let zoomed = true; // a window around the label (drones are 10-80 px of a large frame), or all
let view = { x0: 0, y0: 0, s: 1 }; // canvas px = (image px - x0|y0) * s
const WIDTH = 960; // canvas px
const history = []; // answers to undo: {id, before}

async function api(path, options = {}) {
  const headers = Object.assign({ "X-Token": token }, options.headers || {});
  const response = await fetch(path, Object.assign({}, options, { headers }));
  const body = await response.json();
  if (!response.ok) throw new Error(body.error || response.statusText);
  return body;
}

function fitView() {
  // The whole frame, or a window of the frame's aspect around the labels: at least 4 times
  // their extent and 160 px, inside the frame.
  const item = queue[current];
  const shown = boxes.length ? boxes : item.autolabel;
  if (!zoomed || !shown.length) {
    view = { x0: 0, y0: 0, s: WIDTH / item.width };
  } else {
    const x1 = Math.min(...shown.map((b) => b[0])), x2 = Math.max(...shown.map((b) => b[2]));
    const y1 = Math.min(...shown.map((b) => b[1])), y2 = Math.max(...shown.map((b) => b[3]));
    const aspect = item.height / item.width;
    const w = Math.min(item.width, Math.max(160, 4 * (x2 - x1), 4 * (y2 - y1) / aspect));
    const h = w * aspect;
    const x0 = Math.max(0, Math.min(item.width - w, (x1 + x2) / 2 - w / 2));
    const y0 = Math.max(0, Math.min(item.height - h, (y1 + y2) / 2 - h / 2));
    view = { x0, y0, s: WIDTH / w };
  }
  canvas.width = WIDTH;
  canvas.height = Math.round(WIDTH * item.height / item.width);
  canvas.dataset.view = JSON.stringify(view);
}

function rect(b) {
  const s = view.s;
  ctx.strokeRect((b[0] - view.x0) * s, (b[1] - view.y0) * s, (b[2] - b[0]) * s, (b[3] - b[1]) * s);
}

function draw() {
  const item = queue[current];
  const s = view.s;
  ctx.imageSmoothingEnabled = false; // pixels as they are: the rotors are a pixel or two
  ctx.drawImage(image, view.x0, view.y0, canvas.width / s, canvas.height / s, 0, 0, canvas.width, canvas.height);
  ctx.lineWidth = 2;
  ctx.setLineDash([6, 4]);
  ctx.strokeStyle = "#7c7";
  for (const b of item.autolabel) rect(b);
  if (item.detection.length) {
    ctx.strokeStyle = "#6af";
    ctx.setLineDash([2, 3]);
    rect(item.detection);
    ctx.fillStyle = "#6af";
    ctx.font = "14px system-ui";
    const d = item.detection;
    ctx.fillText(d[4].toFixed(2), (d[0] - view.x0) * s, (d[1] - view.y0) * s - 4);
  }
  ctx.setLineDash([]);
  ctx.strokeStyle = item.answer === "reject" ? "#f77" : "#fc6";
  for (const b of boxes) {
    rect(b);
    ctx.fillStyle = ctx.strokeStyle;
    for (const [x, y] of corners(b)) ctx.fillRect((x - view.x0) * s - 4, (y - view.y0) * s - 4, 8, 8);
  }
  const answered = queue.filter((q) => q.answer).length;
  document.getElementById("progress").innerHTML =
    `<b>${current + 1}</b> of ${queue.length} (${answered} answered)`;
  document.getElementById("where").textContent = `${item.flight} / ${item.frame}`;
  const odd = Object.entries(item.signals).filter(([, v]) => v > 0)
    .map(([k, v]) => `${k} ${v.toFixed(2)}`).join(", ");
  document.getElementById("why").textContent =
    `${item.purpose} #${item.rank}, score ${item.score.toFixed(2)}${odd ? " (" + odd + ")" : ""}`;
  const status = document.getElementById("status");
  status.className = item.answer ? `answer-${item.answer}` : "";
  status.textContent = item.answer ? `answered: ${item.answer}${item.reason ? " (" + item.reason + ")" : ""}`
    : mode ? `drag to ${mode === "add" ? "add a drone" : "draw the box"}` : "not answered";
  canvas.dataset.frame = item.frame;
  canvas.dataset.answer = item.answer || "";
}

function corners(b) {
  return [[b[0], b[1]], [b[2], b[1]], [b[0], b[3]], [b[2], b[3]]];
}

function show(k) {
  current = Math.max(0, Math.min(queue.length - 1, k));
  const item = queue[current];
  boxes = item.boxes.map((b) => b.slice());
  mode = null;
  image = new Image();
  image.onload = () => {
    fitView();
    draw();
    canvas.dataset.ready = String(item.id);
  };
  canvas.dataset.ready = "";
  image.src = `/api/image/${item.id}?token=${encodeURIComponent(token)}`;
}

async function answer(kind, reason = "") {
  const item = queue[current];
  history.push({ id: item.id, before: { answer: item.answer, boxes: item.boxes, reason: item.reason } });
  const sent = kind === "reject" ? [] : boxes;
  queue[current] = await api(`/api/answer/${item.id}`, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ answer: kind, boxes: sent, reason }),
  });
  boxes = queue[current].boxes.map((b) => b.slice());
  draw();
}

async function undo() {
  const last = history.pop();
  if (!last) return;
  const k = queue.findIndex((q) => q.id === last.id);
  const kind = last.before.answer || "undo";
  queue[k] = await api(`/api/answer/${last.id}`, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ answer: kind, boxes: last.before.boxes, reason: last.before.reason || "" }),
  });
  show(k);
}

function same(a, b) {
  return a.length === b.length && a.every((x, i) => x.every((v, j) => Math.abs(v - b[i][j]) < 0.5));
}

function atPointer(event) {
  // image px under the pointer, and screen px per image px
  const r = canvas.getBoundingClientRect();
  const s = view.s * r.width / canvas.width;
  return [view.x0 + (event.clientX - r.left) / s, view.y0 + (event.clientY - r.top) / s, s];
}

canvas.addEventListener("mousedown", (event) => {
  const [x, y, s] = atPointer(event);
  if (mode) {
    drag = { drawing: true, start: [x, y], add: mode === "add" };
    if (!drag.add) boxes = [];
    boxes.push([x, y, x, y]);
    return;
  }
  for (const b of boxes) {
    const c = corners(b).findIndex(([cx, cy]) => Math.hypot(cx - x, cy - y) * s <= HANDLE);
    if (c >= 0) {
      drag = { box: b, corner: c };
      return;
    }
  }
});

canvas.addEventListener("mousemove", (event) => {
  if (!drag) return;
  const [x, y] = atPointer(event);
  const item = queue[current];
  const cx = Math.max(0, Math.min(item.width, x));
  const cy = Math.max(0, Math.min(item.height, y));
  if (drag.drawing) {
    const b = boxes[boxes.length - 1];
    [b[0], b[1], b[2], b[3]] = [drag.start[0], drag.start[1], cx, cy];
  } else {
    const b = drag.box;
    if (drag.corner === 0 || drag.corner === 2) b[0] = cx; else b[2] = cx;
    if (drag.corner === 0 || drag.corner === 1) b[1] = cy; else b[3] = cy;
  }
  draw();
});

window.addEventListener("mouseup", async () => {
  if (!drag) return;
  drag = null;
  mode = null;
  boxes = boxes.map((b) => [Math.min(b[0], b[2]), Math.min(b[1], b[3]), Math.max(b[0], b[2]), Math.max(b[1], b[3])])
    .filter((b) => b[2] - b[0] >= 1 && b[3] - b[1] >= 1);
  await answer(same(boxes, queue[current].autolabel) ? "accept" : "fix");
});

window.addEventListener("keydown", async (event) => {
  if (!queue.length) return;
  const key = event.key;
  if (key === "a" || key === "Enter") await answer(same(boxes, queue[current].autolabel) ? "accept" : "fix");
  else if (key === "r") await answer("reject", "no drone");
  else if (key === "b") await answer("reject", "bad frame");
  else if (key === "d") { mode = "draw"; draw(); }
  else if (key === "m") { mode = "add"; draw(); }
  else if (key === "z") { zoomed = !zoomed; fitView(); draw(); }
  else if (key === "u") await undo();
  else if (key === "ArrowRight" || key === " " || key === "n") show(current + 1);
  else if (key === "ArrowLeft" || key === "p") show(current - 1);
  else return;
  event.preventDefault();
  if (["a", "Enter", "r", "b"].includes(key) && current < queue.length - 1) show(current + 1);
});

api("/api/queue").then((items) => {
  queue = items;
  const first = queue.findIndex((q) => !q.answer); // reopening resumes where you left
  show(first < 0 ? queue.length - 1 : first);
}).catch((e) => { document.getElementById("progress").textContent = `error: ${e.message}`; });
