#!/usr/bin/env node
// A static file server for the example page: ``node web/examples/serve.js [PORT]`` serves
// web/ on http://127.0.0.1:PORT/ (default 8000); open /examples/ in a browser
// (a microphone needs localhost or https).
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "..");
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".json": "application/json", ".vrm": "model/gltf-binary",
  ".wav": "audio/wav", ".css": "text/css" };

/** Serve web/ on ``port`` (0: a free one); resolves to the listening server. */
export function serve(port = 8000, host = "127.0.0.1", extra = {}) {
  const server = http.createServer((req, res) => {
    const url = decodeURIComponent(new URL(req.url, "http://x").pathname);
    if (extra[url]) {
      res.writeHead(200, { "content-type": TYPES[path.extname(url)] ?? "application/octet-stream" });
      return res.end(extra[url]);
    }
    let file = path.join(ROOT, url);
    if (!file.startsWith(ROOT)) return res.writeHead(403).end();
    if (fs.existsSync(file) && fs.statSync(file).isDirectory()) file = path.join(file, "index.html");
    fs.readFile(file, (err, data) => {
      if (err) return res.writeHead(404).end("not found");
      res.writeHead(200, { "content-type": TYPES[path.extname(file)] ?? "application/octet-stream", "cache-control": "no-store" });
      res.end(data);
    });
  });
  return new Promise((resolve) => server.listen(port, host, () => resolve(server)));
}

if (process.argv[1] === fileURLToPath(import.meta.url)) {
  const server = await serve(Number(process.argv[2] ?? 8000));
  process.stdout.write(`gazeshare example: http://127.0.0.1:${server.address().port}/examples/\n`);
}
