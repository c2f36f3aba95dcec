// A strip chart on a <canvas>: the last `capacity` points of one series, autoscaled, with
// optional vertical marks (episode ends). Shared by the viewer and the runs page.
"use strict";

class StripChart {
  constructor(parent, title, capacity = 300) {
    this.title = title;
    this.capacity = capacity;
    this.points = []; // [x, y]
    this.marks = []; // x values
    this.received = 0; // every point ever pushed, kept or not
    this.box = document.createElement("figure");
    this.box.className = "chart";
    this.box.dataset.series = title;
    const caption = document.createElement("figcaption");
    this.label = document.createElement("span");
    this.label.textContent = title;
    this.value = document.createElement("span");
    this.value.className = "value";
    caption.append(this.label, this.value);
    this.canvas = document.createElement("canvas");
    this.canvas.width = 360;
    this.canvas.height = 110;
    this.box.append(caption, this.canvas);
    parent.append(this.box);
    this.draw();
  }

  push(x, y) {
    if (y === null || y === undefined || !Number.isFinite(y)) return;
    this.points.push([x, y]);
    this.received += 1;
    if (this.points.length > this.capacity) this.points.shift();
    const oldest = this.points[0][0];
    while (this.marks.length && this.marks[0] < oldest) this.marks.shift();
    this.value.textContent = formatNumber(y);
  }

  mark(x) {
    this.marks.push(x);
  }

  clear() {
    this.points = [];
    this.marks = [];
    this.value.textContent = "";
    this.draw();
  }

  remove() {
    this.box.remove();
  }

  draw() {
    const c = this.canvas.getContext("2d");
    const { width: w, height: h } = this.canvas;
    const pad = { left: 46, right: 6, top: 6, bottom: 16 };
    c.clearRect(0, 0, w, h);
    c.fillStyle = "#fff";
    c.fillRect(0, 0, w, h);
    c.strokeStyle = "#ccc";
    c.strokeRect(pad.left, pad.top, w - pad.left - pad.right, h - pad.top - pad.bottom);
    if (this.points.length === 0) {
      c.fillStyle = "#999";
      c.font = "11px sans-serif";
      c.fillText("no points yet", pad.left + 8, h / 2);
      return;
    }
    let [x0, x1] = [this.points[0][0], this.points[this.points.length - 1][0]];
    let ys = this.points.map((p) => p[1]);
    let [y0, y1] = [Math.min(...ys), Math.max(...ys)];
    if (x1 === x0) x1 = x0 + 1;
    if (y1 === y0) {
      y0 -= Math.abs(y0) * 0.1 + 0.5;
      y1 += Math.abs(y1) * 0.1 + 0.5;
    }
    const sx = (x) => pad.left + ((x - x0) / (x1 - x0)) * (w - pad.left - pad.right);
    const sy = (y) => h - pad.bottom - ((y - y0) / (y1 - y0)) * (h - pad.top - pad.bottom);
    c.strokeStyle = "#e8b0b0";
    for (const m of this.marks) {
      c.beginPath();
      c.moveTo(sx(m), pad.top);
      c.lineTo(sx(m), h - pad.bottom);
      c.stroke();
    }
    c.strokeStyle = "#1f5fa8";
    c.lineWidth = 1.5;
    c.beginPath();
    this.points.forEach(([x, y], i) => (i ? c.lineTo(sx(x), sy(y)) : c.moveTo(sx(x), sy(y))));
    c.stroke();
    if (this.points.length === 1) {
      c.fillStyle = "#1f5fa8";
      c.fillRect(sx(x0) - 2, sy(this.points[0][1]) - 2, 4, 4);
    }
    c.lineWidth = 1;
    c.fillStyle = "#555";
    c.font = "10px sans-serif";
    c.fillText(formatNumber(y1), 2, pad.top + 8);
    c.fillText(formatNumber(y0), 2, h - pad.bottom);
    c.fillText(formatNumber(x0), pad.left, h - 3);
    const right = formatNumber(x1);
    c.fillText(right, w - pad.right - c.measureText(right).width, h - 3);
  }
}

function formatNumber(v) {
  if (!Number.isFinite(v)) return String(v);
  const a = Math.abs(v);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(2);
  return String(Math.round(v * 1000) / 1000);
}

// The JSON API with the page's bearer token (when one is entered); errors carry the server's
// `{"code", "message"}`.
async function api(method, path, body, token, accept) {
  const headers = {};
  if (token) headers["Authorization"] = "Bearer " + token;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const response = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
    cache: "no-store",
  });
  if (!response.ok) {
    let message = response.status + " " + response.statusText;
    try {
      const e = await response.json();
      message = `${e.code}: ${e.message}`;
    } catch (_) {}
    throw new Error(message);
  }
  return accept === "blob" ? response.blob() : response.json();
}
