-- Walking speed against stride length (and cadence) across captures: one row per capture and
-- side, means over its whole gait cycles (strike to strike of one foot).
SELECT c.dataset, c.subject_id, c.trial, g.side,
       count(*) AS cycles,
       round(avg(g.speed_m_s), 3) AS speed_m_s,
       round(avg(g.stride_length_m), 3) AS stride_length_m,
       round(avg(g.cadence_steps_min), 1) AS cadence_steps_min
FROM gait_cycles g JOIN captures c USING (capture_id)
GROUP BY ALL
ORDER BY speed_m_s
