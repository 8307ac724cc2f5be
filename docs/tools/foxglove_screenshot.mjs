// A screenshot of Foxglove Studio (a local build of its web app, docs/tools/build_foxglove_studio.sh)
// showing a capturekit run with docs/foxglove-layout.json. A documentation command, not a test:
// see docs/tools/README.md for the exact commands.
//
//   NODE_PATH=DIR/node_modules node docs/tools/foxglove_screenshot.mjs \
//     --studio /tmp/foxglove/src/web/.webpack --mcap FILE.mcap --layout docs/foxglove-layout.json \
//     --time 2010-01-01T00:01:10Z --out docs/img/foxglove_layout.png
//
// Two servers on 127.0.0.1: the built app, and the MCAP file with HTTP Range requests and CORS
// headers (Studio's remote-file source reads it in pieces). Chromium (--chromium, default
// /usr/bin/chromium) runs headless under playwright-core. The layout goes in through Studio's own
// "View > Import layout from file…" action; the browser's file picker, which a headless browser
// cannot show, is answered with the layout file's content.

import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { createRequire } from "node:module";
import { parseArgs } from "node:util";

const require = createRequire(import.meta.url);
const { chromium } = require("playwright-core");

const { values: args } = parseArgs({
  options: {
    studio: { type: "string" },
    mcap: { type: "string" },
    layout: { type: "string", default: "docs/foxglove-layout.json" },
    time: { type: "string" },
    out: { type: "string", default: "docs/img/foxglove_layout.png" },
    chromium: { type: "string", default: "/usr/bin/chromium" },
    width: { type: "string", default: "1600" },
    height: { type: "string", default: "1000" },
    settle: { type: "string", default: "180" },
    debug: { type: "string" },
  },
});
for (const key of ["studio", "mcap", "time"]) {
  if (!args[key]) {
    console.error(`missing --${key}`);
    process.exit(2);
  }
}

const TYPES = {
  ".html": "text/html",
  ".js": "text/javascript",
  ".css": "text/css",
  ".json": "application/json",
  ".wasm": "application/wasm",
  ".svg": "image/svg+xml",
  ".png": "image/png",
  ".ico": "image/x-icon",
  ".woff2": "font/woff2",
};

/** Serves the built app: files under root, index.html for anything else (a single-page app). */
function serveStudio(root) {
  return http.createServer((req, res) => {
    const url = new URL(req.url, "http://localhost");
    let file = path.join(root, path.normalize(decodeURIComponent(url.pathname)));
    if (!file.startsWith(root) || !fs.existsSync(file) || fs.statSync(file).isDirectory()) {
      file = path.join(root, "index.html");
    }
    res.writeHead(200, {
      "content-type": TYPES[path.extname(file)] ?? "application/octet-stream",
      // as Studio's own dev server: cross-origin isolation
      "cross-origin-opener-policy": "same-origin",
      "cross-origin-embedder-policy": "credentialless",
    });
    fs.createReadStream(file).pipe(res);
  });
}

/** Serves one file with Range requests and the CORS headers Studio's remote-file source needs. */
function serveFile(file) {
  const size = fs.statSync(file).size;
  const stamp = fs.statSync(file).mtime.toUTCString();
  return http.createServer((req, res) => {
    const cors = {
      "access-control-allow-origin": "*",
      "access-control-allow-headers": "range",
      "access-control-expose-headers": "accept-ranges, content-range, content-length, last-modified",
      "accept-ranges": "bytes",
      "last-modified": stamp,
      "cross-origin-resource-policy": "cross-origin",
    };
    if (req.method === "OPTIONS") {
      res.writeHead(204, cors);
      res.end();
      return;
    }
    const match = /^bytes=(\d+)-(\d*)$/.exec(req.headers.range ?? "");
    if (!match) {
      res.writeHead(200, { ...cors, "content-length": size, "content-type": "application/octet-stream" });
      if (req.method === "HEAD") {
        res.end();
      } else {
        fs.createReadStream(file).pipe(res);
      }
      return;
    }
    const start = Number(match[1]);
    const end = Math.min(match[2] ? Number(match[2]) : size - 1, size - 1);
    res.writeHead(206, {
      ...cors,
      "content-range": `bytes ${start}-${end}/${size}`,
      "content-length": end - start + 1,
      "content-type": "application/octet-stream",
    });
    fs.createReadStream(file, { start, end }).pipe(res);
  });
}

function listen(server) {
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server.address().port)));
}

const studioRoot = path.resolve(args.studio);
const mcapFile = path.resolve(args.mcap);
const layoutText = fs.readFileSync(args.layout, "utf8");
JSON.parse(layoutText); // a broken layout file fails here, not in the app
const studioServer = serveStudio(studioRoot);
const fileServer = serveFile(mcapFile);
const studioPort = await listen(studioServer);
const filePort = await listen(fileServer);
const dataUrl = `http://127.0.0.1:${filePort}/${path.basename(mcapFile)}`;
const appUrl =
  `http://127.0.0.1:${studioPort}/?ds=remote-file&ds.url=${encodeURIComponent(dataUrl)}` +
  `&time=${encodeURIComponent(args.time)}`;

const browser = await chromium.launch({
  executablePath: args.chromium,
  headless: true,
  // WebGL on the CPU (SwiftShader) for the 3D panel in a machine without a GPU
  args: ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
});
let failed = false;
try {
  const page = await browser.newPage({
    viewport: { width: Number(args.width), height: Number(args.height) },
    deviceScaleFactor: 1,
  });
  page.on("console", (msg) => {
    if (msg.type() === "error" || args.debug) {
      console.error(`[browser ${msg.type()}] ${msg.text()}`);
    }
  });
  page.on("pageerror", (err) => console.error(`[page error] ${err.message}`));
  await page.addInitScript((text) => {
    // The answer to Studio's "Import layout from file…" picker (File System Access API).
    window.showOpenFilePicker = async () => [
      { kind: "file", name: "foxglove-layout.json", getFile: async () => new File([text], "foxglove-layout.json", { type: "application/json" }) },
    ];
  }, layoutText);

  console.log(`open ${appUrl}`);
  await page.goto(appUrl, { waitUntil: "load" });
  const shot = async (name) => {
    if (args.debug) {
      await page.screenshot({ path: path.join(args.debug, `${name}.png`) });
    }
  };
  await page.waitForTimeout(5000);
  await shot("1-opened");

  // View > Import layout from file…
  await page.locator("#app-menu-button").click();
  await page.getByTestId("app-menu-view").hover();
  await shot("2-menu");
  await page.getByText("Import layout from file").click();
  await page.waitForTimeout(2000);
  // The panels only: the left sidebar (panel settings) closed.
  await page.getByRole("button", { name: "Hide left sidebar" }).click();
  await shot("3-imported");

  // Let every panel load and draw: the 3D panel loads the URDFs, the plots read the whole file
  // in blocks. Done when the page has not changed for two looks in a row (at most --settle s).
  await page.mouse.move(0, Number(args.height) / 2);
  const deadline = Date.now() + Number(args.settle) * 1000;
  let previous;
  let same = 0;
  while (same < 2 && Date.now() < deadline) {
    await page.waitForTimeout(4000);
    const image = await page.screenshot();
    same = previous && image.equals(previous) ? same + 1 : 0;
    previous = image;
  }
  if (same < 2) {
    throw new Error(`the page still changed after --settle ${args.settle} s`);
  }
  await page.screenshot({ path: args.out });
  console.log(`wrote ${args.out}`);
} catch (err) {
  failed = true;
  console.error(err);
} finally {
  await browser.close();
  studioServer.close();
  fileServer.close();
}
process.exit(failed ? 1 : 0);
