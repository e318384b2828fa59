-- Joint loads with and without a carried load (run `gaitware dynamics --load back=10kg` first;
-- any --load variant shows): per capture, joint and DOF, the peak |moment| as measured and with
-- the load, in N m and per kg of body (the body without the load), and the ratio.
WITH peak AS (
  SELECT walk_id AS capture_id, variant, joint, dof, max(abs(torque_nm)) AS nm, max(abs(torque_nm_per_kg)) AS nm_kg
  FROM joint_loads
  WHERE known AND (variant = 'as_measured' OR variant LIKE 'load_%')
  GROUP BY ALL
)
SELECT l.capture_id, l.variant AS load, l.joint, l.dof,
       round(m.nm, 1) AS peak_nm, round(l.nm, 1) AS peak_nm_loaded,
       round(m.nm_kg, 3) AS peak_nm_per_kg, round(l.nm_kg, 3) AS peak_nm_per_kg_loaded,
       round(l.nm / m.nm, 3) AS ratio
FROM peak l JOIN peak m ON m.capture_id = l.capture_id AND m.joint = l.joint AND m.dof = l.dof
                        AND m.variant = 'as_measured'
WHERE l.variant LIKE 'load_%' AND (l.joint LIKE 'hip%' OR l.joint LIKE 'knee%' OR l.joint LIKE 'ankle%')
ORDER BY l.capture_id, l.variant, l.joint, l.dof
