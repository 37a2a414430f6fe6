// Counts the base-coloured (orange) pixels in a screenshot, and the treat's
// yellow ones, with a tiny PNG reader (8-bit RGB/RGBA, not interlaced: what
// Chromium writes).
//   node test/pixels.mjs SHOT.png [--min-base N]
// Prints {"width","height","base":count,"base_box":[x0,y0,x1,y1],"treat":count,"base_rgb_min","base_rgb_max","base_rgb_mean"};
// exits 1 when fewer than --min-base (default 1) base pixels are found.
import { readFileSync } from 'node:fs';
import { inflateSync } from 'node:zlib';

export function readPng(buf) {
  const sig = [137, 80, 78, 71, 13, 10, 26, 10];
  sig.forEach((b, i) => { if (buf[i] !== b) throw new Error('not a PNG file'); });
  let off = 8, width = 0, height = 0, depth = 0, ctype = 0, interlace = 0;
  const idat = [];
  while (off < buf.length) {
    const len = buf.readUInt32BE(off);
    const type = buf.toString('latin1', off + 4, off + 8);
    const data = buf.subarray(off + 8, off + 8 + len);
    if (type === 'IHDR') {
      width = data.readUInt32BE(0); height = data.readUInt32BE(4);
      depth = data[8]; ctype = data[9]; interlace = data[12];
    } else if (type === 'IDAT') idat.push(data);
    else if (type === 'IEND') break;
    off += 12 + len;
  }
  if (depth !== 8 || (ctype !== 2 && ctype !== 6) || interlace !== 0) {
    throw new Error(`unsupported PNG (bit depth ${depth}, colour type ${ctype}, interlace ${interlace})`);
  }
  const bpp = ctype === 6 ? 4 : 3;
  const raw = inflateSync(Buffer.concat(idat));
  const stride = width * bpp;
  const px = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const f = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    const row = px.subarray(y * stride, (y + 1) * stride);
    const up = y > 0 ? px.subarray((y - 1) * stride, y * stride) : null;
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? row[x - bpp] : 0;
      const b = up ? up[x] : 0;
      const c = up && x >= bpp ? up[x - bpp] : 0;
      let v = src[x];
      if (f === 1) v += a;
      else if (f === 2) v += b;
      else if (f === 3) v += (a + b) >> 1;
      else if (f === 4) {
        const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      row[x] = v & 255;
    }
  }
  return { width, height, bpp, px };
}

/** The base's orange (#ff6a00 lit and shaded): red high, green mid, blue low. */
export function isBase(r, g, b) {
  return r >= 110 && b <= 40 && g >= 0.22 * r && g <= 0.55 * r;
}

/** The treat's yellow (#ffd21f): red and green high, blue low. */
export function isTreat(r, g, b) {
  return r >= 150 && g >= 0.72 * r && g <= 0.95 * r && b <= 0.45 * g;
}

if (process.argv[1] && process.argv[1].endsWith('pixels.mjs')) {
  const args = process.argv.slice(2);
  let minBase = 1;
  const pos = [];
  for (let i = 0; i < args.length; i++) {
    if (args[i] === '--min-base') minBase = Number(args[++i]);
    else pos.push(args[i]);
  }
  if (pos.length !== 1) {
    console.error('usage: node test/pixels.mjs SHOT.png [--min-base N]');
    process.exit(2);
  }
  const { width, height, bpp, px } = readPng(readFileSync(pos[0]));
  let base = 0, treat = 0, x0 = width, y0 = height, x1 = -1, y1 = -1;
  const lo = [255, 255, 255], hi = [0, 0, 0], sum = [0, 0, 0];
  for (let y = 0; y < height; y++) {
    for (let x = 0; x < width; x++) {
      const o = (y * width + x) * bpp;
      const r = px[o], g = px[o + 1], b = px[o + 2];
      if (isBase(r, g, b)) {
        base++;
        x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
        [r, g, b].forEach((v, k) => { lo[k] = Math.min(lo[k], v); hi[k] = Math.max(hi[k], v); sum[k] += v; });
      } else if (isTreat(r, g, b)) treat++;
    }
  }
  const out = {
    width, height, base, base_box: base ? [x0, y0, x1, y1] : null, treat,
    base_rgb_min: base ? lo : null, base_rgb_max: base ? hi : null,
    base_rgb_mean: base ? sum.map((s) => Math.round(s / base)) : null,
  };
  console.log(JSON.stringify(out));
  if (base < minBase) {
    console.error(`pixels: ${base} base-coloured pixels, fewer than ${minBase}`);
    process.exit(1);
  }
}
