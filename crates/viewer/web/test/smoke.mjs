// End-to-end check of the web part on its own: synthetic episodes (1 and 2
// side by side) -> page -> headless Chromium screenshots -> base pixels counted.
//   node test/smoke.mjs [--chromium /usr/bin/chromium] [--keep DIR]
import { execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, mkdirSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { readPng, isBase } from './pixels.mjs';

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, '..');
const args = process.argv.slice(2);
let chromium = '/usr/bin/chromium';
let keep = null;
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--chromium') chromium = args[++i];
  else if (args[i] === '--keep') keep = args[++i];
}
const dir = keep ? resolve(keep) : mkdtempSync(join(tmpdir(), 'pedigree-viewer-smoke-'));
mkdirSync(dir, { recursive: true });
const node = (script, ...a) => execFileSync(process.execPath, [join(root, script), ...a], { cwd: root, encoding: 'utf8', stdio: ['ignore', 'pipe', 'inherit'] });

function basePixels(png) {
  const { width, height, bpp, px } = readPng(readFileSync(png));
  let n = 0;
  for (let i = 0; i < width * height; i++) if (isBase(px[i * bpp], px[i * bpp + 1], px[i * bpp + 2])) n++;
  return n;
}

let failed = 0, passed = 0;
try {
  for (const episodes of [1, 2]) {
    const ep = join(dir, `ep${episodes}.json`), page = join(dir, `page${episodes}.html`), prefix = join(dir, `shot${episodes}`);
    node('test/fake-episode.mjs', ep, '--episodes', String(episodes), '--frames', '300');
    node('build-page.mjs', ep, page);
    const t0 = Date.now();
    const out = JSON.parse(node('test/screenshot.mjs', page, prefix, '--chromium', chromium).trim().split('\n').pop());
    const secs = ((Date.now() - t0) / 1000).toFixed(1);
    const counts = out.shots.map(basePixels);
    const same = readFileSync(out.shots[0]).equals(readFileSync(out.shots[1]));
    const ok = out.frames === 300 && out.episodes === episodes && out.frame_shown[0] === 0 && out.frame_shown[1] === 149 &&
      counts.every((c) => c >= 1500 * episodes) && !same;
    console.log(`${ok ? 'ok  ' : 'FAIL'} ${episodes} episode(s): ${secs} s, base pixels ${counts.join(' / ')}, frames shown ${out.frame_shown}, shots ${same ? 'identical' : 'differ'}`);
    if (ok) passed++;
    else failed++;
  }
} catch (e) {
  console.error(`smoke: ${e.message}`);
  failed++;
} finally {
  if (!keep) rmSync(dir, { recursive: true, force: true });
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed ? 1 : 0);
