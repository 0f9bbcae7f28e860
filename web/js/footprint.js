// The forklift's footprint in base_link (x forward, y left), metres.
// Mirrors robot/params.py DEFAULT_PARAMS (chassis, two fork tines); tests/test_console_static.py
// checks these figures against the Python ones. A server that reports its own footprint
// (GET /api/robot/info -> {footprint: {chassis, tines}}) overrides them at sign-in.
export const PARAMS = {
  chassis_x_m: [-0.85, 0.1],
  chassis_y_m: [-0.31, 0.31],
  tine_x_m: [0.1, 0.7],
  tine_width_m: 0.1,
  tine_centres_y_m: [-0.2, 0.2],
  wheelbase_m: 0.7,
  laser_x_m: 0.12,
};

function rect(x0, x1, y0, y1) { return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]; }

export let FOOTPRINT = build(PARAMS);

export function build(p) {
  const chassis = rect(p.chassis_x_m[0], p.chassis_x_m[1], p.chassis_y_m[0], p.chassis_y_m[1]);
  const half = p.tine_width_m / 2;
  const tines = p.tine_centres_y_m.map((yc) => rect(p.tine_x_m[0], p.tine_x_m[1], yc - half, yc + half));
  return { chassis, tines, wheelbase: p.wheelbase_m, laser_x: p.laser_x_m };
}

export function setFootprint(fp) {
  if (fp && Array.isArray(fp.chassis) && Array.isArray(fp.tines)) {
    FOOTPRINT = { ...FOOTPRINT, chassis: fp.chassis, tines: fp.tines };
  }
}
