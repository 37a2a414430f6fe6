// Bundles src/main.js (with three.js and OrbitControls) into one minified IIFE.
//   node build.mjs                      -> dist/viewer.js
//   VIEWER_OUT=/abs/path/viewer.js node build.mjs
// Exits non-zero if the bundle could not be pasted into the page template as is.
import { build } from 'esbuild';
import { mkdirSync, writeFileSync } from 'node:fs';
import { dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));

/** Returns the bundled viewer as a string. */
export async function bundle() {
  const result = await build({
    entryPoints: [resolve(here, 'src/main.js')],
    absWorkingDir: here,
    bundle: true,
    format: 'iife',
    minify: true,
    target: ['es2020'],
    platform: 'browser',
    legalComments: 'eof',
    charset: 'utf8',
    write: false,
    logLevel: 'warning',
  });
  const js = result.outputFiles[0].text;
  checkBundle(js);
  return js;
}

/** The bundle goes inside a plain <script> element by text substitution. */
export function checkBundle(js) {
  if (/<\/script/i.test(js)) throw new Error('bundle contains "</script", which would end its <script> element');
  if (/<!--/.test(js)) throw new Error('bundle contains "<!--", which changes how <script> content is parsed');
  for (const p of ['__PEDIGREE_VIEWER' + '_JS__', '__PEDIGREE_EPISODE' + '_JSON__']) {
    if (js.includes(p)) throw new Error(`bundle contains the placeholder ${p}`);
  }
}

async function main() {
  const out = resolve(process.env.VIEWER_OUT || resolve(here, 'dist/viewer.js'));
  const js = await bundle();
  mkdirSync(dirname(out), { recursive: true });
  writeFileSync(out, js);
  console.log(`viewer bundle: ${out} (${Buffer.byteLength(js)} bytes)`);
}

if (process.argv[1] && resolve(process.argv[1]) === fileURLToPath(import.meta.url)) {
  main().catch((e) => {
    console.error(e && e.message ? e.message : e);
    process.exit(1);
  });
}
