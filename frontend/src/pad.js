// Hand-guiding pad: press and hold a direction to push the robot along ±x/±y/±z (base frame)
// at the flange (hand guiding: the human's wrench F_H) or on the drill bit (tool contact, F^T).
// While held it sends a push every PERIOD_MS lasting a bit longer, so the push stops by
// itself when the finger lifts or the connection drops. The pad is disabled (and a held
// direction stops) while a reflex stop is latched.

const PERIOD_MS = 100;
const DURATION_S = 0.25;

const DIRS = {
  "+x": [1, 0, 0],
  "-x": [-1, 0, 0],
  "+y": [0, 1, 0],
  "-y": [0, -1, 0],
  "+z": [0, 0, 1],
  "-z": [0, 0, -1],
};

export function setupPad(root, conn, onError) {
  const magnitude = root.querySelector("[data-testid=pad-force]");
  const magnitudeOut = root.querySelector("[data-testid=pad-force-value]");
  const pointSel = root.querySelector("[data-testid=pad-point]");
  let timer = null;
  let active = null;

  const send = (dir) => {
    const f = Number(magnitude.value);
    const force = DIRS[dir].map((c) => c * f);
    conn
      .command("push", { point: pointSel.value, force, torque: [0, 0, 0], duration_s: DURATION_S })
      .then((ack) => {
        if (!ack.ok) onError(ack);
      })
      .catch(() => {});
  };

  const stop = () => {
    if (timer) clearInterval(timer);
    timer = null;
    if (active) active.classList.remove("held");
    active = null;
  };

  magnitude.addEventListener("input", () => {
    magnitudeOut.textContent = `${magnitude.value} N`;
  });

  for (const btn of root.querySelectorAll("[data-dir]")) {
    const dir = btn.dataset.dir;
    btn.addEventListener("pointerdown", (ev) => {
      ev.preventDefault();
      stop();
      if (btn.disabled) return; // a reflex stop is latched: the twin would refuse the push
      btn.setPointerCapture?.(ev.pointerId);
      active = btn;
      btn.classList.add("held");
      send(dir);
      timer = setInterval(() => (btn.disabled ? stop() : send(dir)), PERIOD_MS);
    });
    for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) {
      btn.addEventListener(type, stop);
    }
    btn.addEventListener("contextmenu", (ev) => ev.preventDefault());
  }
  window.addEventListener("blur", stop);
  document.addEventListener("visibilitychange", () => document.hidden && stop());
}
