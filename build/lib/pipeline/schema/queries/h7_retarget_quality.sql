-- What retargeting each stabilized walk to H7 cost: joint-limit clamps and violations, speed
-- against the limits (and where it slowed the walk for them), foot slide in stance, floor penetration, the ZMP's least margin, the
-- re-stabilization, and how well the robot keeps the human's sagittal curves (correlation).
SELECT walk_id, variant, frames, round(time_scale, 2) AS time_scale, round(slowed_max, 2) AS slowed_max,
       round(slowed_pct, 1) AS slowed_pct, clamps, limit_violations,
       round(max_velocity_ratio, 2) AS max_speed_of_limit, round(foot_slide_mm, 4) AS foot_slide_mm,
       round(penetration_mm, 4) AS penetration_mm, round(min_margin_mm, 1) AS min_margin_mm,
       iterations, round(initial_mean_mm, 1) AS zmp_before_mm, round(final_mean_mm, 2) AS zmp_after_mm,
       round(corr_hip, 3) AS corr_hip, round(corr_knee, 3) AS corr_knee, round(corr_ankle, 3) AS corr_ankle
FROM retarget_quality
ORDER BY walk_id, variant
