// Opens a viewer page in headless Chromium (software WebGL), drives it with
// real input and takes two screenshots: frame 0 and the middle frame.
//   node test/screenshot.mjs PAGE.html OUT_PREFIX [--chromium /usr/bin/chromium] [--timeout-ms 90000] [--frames A,B,...]
// Prints one JSON line to stdout:
//   {"frames":N,"episodes":E,"shots":["OUT_PREFIX-0.png","OUT_PREFIX-1.png"],"frame_shown":[0,mid],"warnings":[…]}
// (warnings: the page's, for shapes it drew as markers)
// (mid = floor((N-1)/2); --frames picks other frames, one OUT_PREFIX-k.png each)
// Exits 1 (message on stderr) on a page error, a console error, a network
// request, or a page that never gets ready.
import { chromium } from 'playwright-core';
import { mkdtempSync, rmSync, existsSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import { pathToFileURL } from 'node:url';
import { CHROMIUM_ARGS } from './chromium.mjs';

function usage() {
  console.error('usage: node test/screenshot.mjs PAGE.html OUT_PREFIX [--chromium /usr/bin/chromium] [--timeout-ms MS] [--frames A,B,...]');
  process.exit(2);
}

const args = process.argv.slice(2);
let exe = '/usr/bin/chromium';
let timeout = 90000;
let wanted = null;
const pos = [];
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--chromium') exe = args[++i];
  else if (args[i] === '--timeout-ms') timeout = Number(args[++i]);
  else if (args[i] === '--frames') wanted = String(args[++i]).split(',').map(Number);
  else if (args[i].startsWith('--')) usage();
  else pos.push(args[i]);
}
if (pos.length !== 2 || !exe || !(timeout > 0) || (wanted && !wanted.every((f) => Number.isInteger(f) && f >= 0))) usage();
const [pagePath, prefix] = pos;
if (!existsSync(pagePath)) {
  console.error(`screenshot: no such page: ${pagePath}`);
  process.exit(1);
}
if (!existsSync(exe)) {
  console.error(`screenshot: no chromium at ${exe} (apt-get install chromium, or pass --chromium PATH)`);
  process.exit(1);
}

const problems = [];
const userDataDir = mkdtempSync(join(tmpdir(), 'pedigree-viewer-chromium-'));
let context;

async function run() {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: exe,
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1280, height: 720 },
    deviceScaleFactor: 1,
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
    if (!url.startsWith('file:') && !url.startsWith('data:') && !url.startsWith('blob:')) {
      problems.push(`network request: ${url}`);
    }
  });
  const check = () => {
    if (problems.length) throw new Error(problems.join('\n'));
  };
  const frames2 = () => page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r()))));

  await page.goto(pathToFileURL(resolve(pagePath)).href, { waitUntil: 'load' });
  try {
    await page.waitForFunction(
      () => (window.pedigreeViewer && (window.pedigreeViewer.ready === true || window.pedigreeViewer.error)),
      null,
      { timeout, polling: 100 },
    );
  } catch (e) {
    check();
    throw new Error(`the viewer did not become ready within ${timeout} ms`);
  }
  check();
  const err = await page.evaluate(() => window.pedigreeViewer.error);
  if (err) throw new Error(`viewer error: ${err}`);

  const info = await page.evaluate(() => ({ frames: window.pedigreeViewer.frames, episodes: window.pedigreeViewer.episodes }));
  if (!(info.frames >= 1)) throw new Error(`viewer reports ${info.frames} frames`);

  // pause with the space bar, as a person would (a click would wait for the
  // button to hold still over several animation frames, slow in software GL)
  if (await page.evaluate(() => window.pedigreeViewer.playing)) await page.keyboard.press('Space');
  if (await page.evaluate(() => window.pedigreeViewer.playing)) throw new Error('the space bar did not pause playback');

  const mid = Math.floor((info.frames - 1) / 2);
  const targets = wanted || [0, mid];
  for (const f of targets) if (f >= info.frames) throw new Error(`frame ${f} is past the last frame (${info.frames - 1})`);
  const shots = [];
  const shown = [];
  for (let s = 0; s < targets.length; s++) {
    await page.$eval('#time', (el, v) => {
      el.value = String(v);
      el.dispatchEvent(new Event('input', { bubbles: true }));
      el.dispatchEvent(new Event('change', { bubbles: true }));
    }, targets[s]);
    await frames2();
    await page.waitForFunction(
      (v) => window.pedigreeViewer.frame === v && window.pedigreeViewer.renderedFrame === v,
      targets[s],
      { timeout, polling: 'raf' },
    );
    await frames2();
    check();
    const path = `${prefix}-${s}.png`;
    await page.screenshot({ path });
    shots.push(path);
    shown.push(await page.evaluate(() => window.pedigreeViewer.frame));
  }
  check();
  const warnings = await page.evaluate(() => window.pedigreeViewer.warnings);
  return { frames: info.frames, episodes: info.episodes, shots, frame_shown: shown, warnings };
}

let code = 0;
try {
  const out = await run();
  process.stdout.write(`${JSON.stringify(out)}\n`);
} catch (e) {
  console.error(`screenshot: ${e && e.message ? e.message : e}`);
  code = 1;
} finally {
  if (context) await context.close().catch(() => {});
  rmSync(userDataDir, { recursive: true, force: true });
}
process.exit(code);
