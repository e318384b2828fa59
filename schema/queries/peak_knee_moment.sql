-- Peak knee moments per subject and side, as measured (inverse dynamics with the plates):
-- internal moment about the knee's flexion axis, N m per kg of body mass; flexion is positive,
-- so the extensor peak of loading response is the most negative. Frames whose loads are unknown
-- (a foot down off the plates) are left out.
SELECT c.dataset, c.subject_id,
       CASE WHEN l.joint = 'knee_l' THEN 'left' ELSE 'right' END AS side,
       round(max(l.torque_nm_per_kg), 3) AS peak_flexion_nm_per_kg,
       round(-min(l.torque_nm_per_kg), 3) AS peak_extension_nm_per_kg,
       count(DISTINCT l.walk_id) AS captures
FROM joint_loads l JOIN captures c ON c.capture_id = l.walk_id
WHERE l.variant = 'as_measured' AND l.joint IN ('knee_l', 'knee_r') AND l.dof = 'flexion' AND l.known
GROUP BY ALL
ORDER BY ALL
