// Opens a run's report/index.html in headless Chromium and checks it as a
// reader would meet it: it renders, every link and image resolves, and the
// page makes no console error and no network request.
//   node test/report-page.mjs INDEX.html [--chromium /usr/bin/chromium] [--timeout-ms 60000] [--screenshot OUT.png]
// Prints one JSON line to stdout:
//   {"title":…,"sections":[…],"svgs":N,"nodes":N,"node_links":N,"cells":N,"cell_titles":N,"images":N,"links":N}
// Exits 1 (message on stderr) on a page error, a console error, a network
// request, a link to a missing file or fragment, or an image that did not load.
import { chromium } from 'playwright-core';
import { mkdtempSync, rmSync, existsSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import { pathToFileURL, fileURLToPath } from 'node:url';
import { CHROMIUM_ARGS } from './chromium.mjs';

function usage() {
  console.error('usage: node test/report-page.mjs INDEX.html [--chromium PATH] [--timeout-ms MS] [--screenshot OUT.png]');
  process.exit(2);
}

const args = process.argv.slice(2);
let exe = '/usr/bin/chromium';
let timeout = 60000;
let shot = null;
const pos = [];
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--chromium') exe = args[++i];
  else if (args[i] === '--timeout-ms') timeout = Number(args[++i]);
  else if (args[i] === '--screenshot') shot = args[++i];
  else if (args[i].startsWith('--')) usage();
  else pos.push(args[i]);
}
if (pos.length !== 1 || !exe || !(timeout > 0)) usage();
const pagePath = resolve(pos[0]);
if (!existsSync(pagePath)) {
  console.error(`report-page: no such page: ${pagePath}`);
  process.exit(1);
}
if (!existsSync(exe)) {
  console.error(`report-page: no chromium at ${exe} (apt-get install chromium, or pass --chromium PATH)`);
  process.exit(1);
}

const problems = [];
const userDataDir = mkdtempSync(join(tmpdir(), 'pedigree-report-chromium-'));
let context;

async function run() {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: exe,
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1280, height: 900 },
    timeout,
  });
  const page = context.pages()[0] || (await context.newPage());
  page.setDefaultTimeout(timeout);
  page.on('pageerror', (err) => problems.push(`page error: ${err && err.message ? err.message : err}`));
  page.on('console', (msg) => {
    if (msg.type() === 'error') problems.push(`console error: ${msg.text()}`);
  });
  page.on('request', (req) => {
    const url = req.url();
    if (!url.startsWith('file:') && !url.startsWith('data:')) problems.push(`network request: ${url}`);
  });
  const url = pathToFileURL(pagePath).href;
  await page.goto(url, { waitUntil: 'load' });
  const info = await page.evaluate(() => {
    const links = [...document.querySelectorAll('a[href]')].map((a) => a.getAttribute('href'));
    const images = [...document.images].map((img) => ({
      alt: img.getAttribute('alt'),
      loaded: img.complete && img.naturalWidth > 0,
    }));
    const ids = [...document.querySelectorAll('[id]')].map((e) => e.id);
    return {
      title: document.title,
      sections: [...document.querySelectorAll('section > h2')].map((h) => h.textContent),
      svgs: document.querySelectorAll('svg').length,
      nodes: document.querySelectorAll('svg g > rect').length,
      node_links: document.querySelectorAll('svg a').length,
      cells: document.querySelectorAll('table.matrix td.score').length,
      cell_titles: [...document.querySelectorAll('table.matrix td.score')].filter((td) => td.title.includes('[')).length,
      images,
      links,
      ids,
      width: document.documentElement.scrollWidth,
    };
  });
  for (const img of info.images) if (!img.loaded) problems.push(`image not loaded: ${img.alt}`);
  for (const href of info.links) {
    if (href.startsWith('#')) {
      if (!info.ids.includes(href.slice(1))) problems.push(`link to a missing fragment: ${href}`);
      continue;
    }
    const target = new URL(href, url);
    if (target.protocol !== 'file:') {
      problems.push(`link off the folder: ${href}`);
      continue;
    }
    if (!existsSync(fileURLToPath(target))) problems.push(`link to a missing file: ${href}`);
  }
  if (shot) await page.screenshot({ path: shot, fullPage: true });
  if (problems.length) throw new Error(problems.join('\n'));
  return {
    title: info.title,
    sections: info.sections,
    svgs: info.svgs,
    nodes: info.nodes,
    node_links: info.node_links,
    cells: info.cells,
    cell_titles: info.cell_titles,
    images: info.images.length,
    links: info.links.length,
  };
}

let code = 0;
try {
  const out = await run();
  process.stdout.write(`${JSON.stringify(out)}\n`);
} catch (e) {
  console.error(`report-page: ${e && e.message ? e.message : e}`);
  code = 1;
} finally {
  if (context) await context.close().catch(() => {});
  rmSync(userDataDir, { recursive: true, force: true });
}
process.exit(code);
