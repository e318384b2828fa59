-- ZMP error before and after stabilization, per walk: the mean and max distance (mm) between
-- the target ZMP and the model's over the control points, iterations, and the least margin of
-- the final ZMP inside the support polygon. Captured, synthesized and retargeted (robot) walks.
SELECT walk_id, variant, body, body_kind, samples,
       round(initial_mean_mm, 2) AS before_mean_mm, round(initial_max_mm, 1) AS before_max_mm,
       round(final_mean_mm, 3) AS after_mean_mm, round(final_max_mm, 2) AS after_max_mm,
       iterations, converged, round(min_margin_mm, 1) AS min_margin_mm
FROM walks
ORDER BY body_kind, walk_id, variant
