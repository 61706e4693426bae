// The resolution the embedded 3D views (the operator page's /viewer/, the Runs page's /replay/)
// draw at: viser's `fixedDpr` (canvas pixels per CSS pixel), passed in the view's URL.
// "?view_dpr=<0.25-2>" in the page's URL sets it ("?view_dpr=auto": viser's own adaptive
// resolution whatever the renderer). Without it, a software WebGL renderer (no GPU:
// SwiftShader, llvmpipe), whose frame costs in proportion to the pixels it shades and shares the
// page's main thread, gets SOFTWARE_DPR; a GPU keeps viser's own adaptive resolution (no
// parameter). window.__cotwinViewDpr reports {dpr, renderer} for the tests.

const SOFTWARE_DPR = 0.5;
const SOFTWARE_RENDERER = /swiftshader|llvmpipe|softpipe|software|basic render driver/i;
const state = { dpr: undefined, renderer: "" };
window.__cotwinViewDpr = state;

function rendererName() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return "";
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER);
    gl.getExtension("WEBGL_lose_context")?.loseContext(); // the probe's context, released
    return String(name || "");
  } catch {
    return "";
  }
}

function chooseDpr() {
  const asked = new URLSearchParams(location.search).get("view_dpr");
  if (asked === "auto") return null;
  if (asked !== null) {
    const v = Number(asked);
    if (Number.isFinite(v) && v >= 0.25 && v <= 2) return v;
    console.warn(`view_dpr=${asked} ignored: a number from 0.25 to 2, or auto`);
  }
  state.renderer = rendererName();
  return SOFTWARE_RENDERER.test(state.renderer) ? SOFTWARE_DPR : null;
}

/** The URL to load a 3D view from: `path` with `query` ({name: value}) and viser's fixedDpr
 * when one applies. */
export function viewerSrc(path, query = {}) {
  if (state.dpr === undefined) state.dpr = chooseDpr();
  const q = new URLSearchParams(query);
  if (state.dpr !== null) q.set("fixedDpr", String(state.dpr));
  const s = q.toString();
  return s ? `${path}?${s}` : path;
}
