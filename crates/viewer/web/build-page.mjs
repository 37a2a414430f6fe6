// Fills src/template.html the way `pedigree record` does, for testing:
//   node build-page.mjs EPISODE.json OUT.html [--js viewer.js]
// Without --js the viewer is bundled fresh from src/ (nothing is written to dist/).
import { readFileSync, writeFileSync } from 'node:fs';
import { dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { bundle, checkBundle } from './build.mjs';

const here = dirname(fileURLToPath(import.meta.url));
const JS = '__PEDIGREE_VIEWER' + '_JS__';
const JSON_ = '__PEDIGREE_EPISODE' + '_JSON__';

/**
 * Single pass, so nothing inserted is searched again; a function, so "$&" etc.
 * stay literal. Every "<" in the JSON becomes \u003c (JSON has "<" only
 * inside strings, where the escape means the same): escaping just "</" would
 * still let "<!--<script>" in a label swallow the element's end tag.
 */
export function fillTemplate(template, js, episodeJson) {
  for (const p of [JS, JSON_]) {
    const n = template.split(p).length - 1;
    if (n !== 1) throw new Error(`template must hold ${p} exactly once (found ${n})`);
  }
  const safeJson = episodeJson.replace(/</g, '\\u003c');
  return template.replace(/__PEDIGREE_(?:VIEWER_JS|EPISODE_JSON)__/g, (m) => (m === JS ? js : safeJson));
}

async function main() {
  const args = process.argv.slice(2);
  let jsPath = null;
  const pos = [];
  for (let i = 0; i < args.length; i++) {
    if (args[i] === '--js') jsPath = args[++i];
    else pos.push(args[i]);
  }
  if (pos.length !== 2) {
    console.error('usage: node build-page.mjs EPISODE.json OUT.html [--js viewer.js]');
    process.exit(2);
  }
  const [episodePath, outPath] = pos;
  const episode = readFileSync(episodePath, 'utf8');
  JSON.parse(episode); // fail early on a broken file
  let js;
  if (jsPath) {
    js = readFileSync(jsPath, 'utf8');
    checkBundle(js);
  } else {
    js = await bundle();
  }
  const template = readFileSync(resolve(here, 'src/template.html'), 'utf8');
  const html = fillTemplate(template, js, episode);
  writeFileSync(outPath, html);
  console.log(`page: ${outPath} (${Buffer.byteLength(html)} bytes; viewer ${Buffer.byteLength(js)} bytes, episode ${Buffer.byteLength(episode)} bytes)`);
}

main().catch((e) => {
  console.error(e && e.message ? e.message : e);
  process.exit(1);
});
