// The robot's own localization judgement (robot.nav.localization), the one its navigator drives by,
// shown as it is: the console applies no score threshold of its own. Green: the scan matches the
// map; amber: localized but uncertain (partial match, or a pose nobody's scan has checked yet);
// red: lost (the navigator will not drive).

const KIND = { localized: "ok", uncertain: "warn", lost: "bad" };
const LABEL = { localized: "Localized", uncertain: "Uncertain", lost: "Lost" };

/** {level, kind, label, text, reason} of a robot state; a robot that reports no level: its flag. */
export function localization(s) {
  if (!s || s.available === false) {
    return { level: "offline", kind: "bad", label: "Offline", text: "robot offline", reason: "no live state from the robot" };
  }
  const level = KIND[s.localization_level] ? s.localization_level : (s.localized ? "localized" : "lost");
  const pct = `${Math.round((s.localization_score || 0) * 100)}%`;
  const text = level === "lost" ? `not localized · ${pct}` : `${level} ${pct}`;
  return { level, kind: KIND[level], label: LABEL[level], text, reason: s.localization_reason || "" };
}
