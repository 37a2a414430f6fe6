// The headless Chromium flags the page tests share (test/screenshot.mjs,
// test/report-page.mjs).

// Headless Chromium without a GPU: --disable-gpu leaves WebGL to SwiftShader
// (software) through ANGLE, which newer Chromium only allows for WebGL when
// asked explicitly (--enable-unsafe-swiftshader). --use-angle=swiftshader
// picks that backend directly instead of probing for a GPU first.
export const CHROMIUM_ARGS = [
  '--no-sandbox',
  '--disable-gpu',
  '--use-angle=swiftshader',
  '--enable-unsafe-swiftshader',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
];
