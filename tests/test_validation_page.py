"""docs/validation.md's renderer (pipeline.report.validation) on a hand-made validation table."""
import duckdb

from pipeline.report import validation


def test_the_page_gives_medians_worsts_and_each_captures_verdict():
    con = duckdb.connect()
    con.execute("CREATE TABLE validation AS SELECT * FROM (VALUES "
                "('a', 'angle', 'knee_r', 'flexion', 'sagittal', 'vicon_pig', 'RKneeAngles', 1.0, 2.0, 0.1, 0.99, 100, 'deg', 'all', 0, 0),"
                "('b', 'angle', 'knee_r', 'flexion', 'sagittal', 'vicon_pig', 'RKneeAngles', 3.0, 5.0, 0.3, 0.95, 100, 'deg', 'all', 0, 0),"
                "('c', 'angle', 'knee_r', 'flexion', 'sagittal', 'vicon_pig', 'RKneeAngles', 8.0, 9.0, 0.3, 0.91, 100, 'deg', 'all', 0, 0),"
                "('s', 'joint_centre', 'hip_r', 'x', NULL, 'opensim', 'm.osim: hip_r', 0.036, 0.036, 0.036, NULL, 1, 'm', 'model', "
                "0.0, -0.036)"
                ") t(capture_id, quantity, joint, dof, plane, reference, reference_output, rms, max_abs, mean_diff, corr, "
                "n_frames, units, phase, ours_mean, reference_mean)")
    con.execute("CREATE TABLE capture_quality AS SELECT * FROM (VALUES ('a', 'kinematics', 'ok'), "
                "('b', 'kinematics', 'implausible'), ('b', 'ingest', 'ok')) t(capture_id, stage, status)")
    page = validation.markdown(con, "a test")
    assert "| vicon_pig | angle | knee_r | flexion | sagittal | deg | 3 | 3 | 8 | 0.95 |" in page
    assert "| b | vicon_pig | angle | deg | 1 | 3 | 3 | implausible |" in page
    assert "| c | vicon_pig | angle | deg | 1 | 8 | 8 | not judged |" in page
    # a model's numbers: their own section, not in the curves' medians
    assert "joint_centre" not in page.split("## Fitted segments")[0]
    assert "| s | joint_centre | hip_r | x | m | 0 | -0.036 | 0.036 |" in page


def test_a_database_without_validation_rows_says_so():
    con = duckdb.connect()
    con.execute("CREATE TABLE validation (capture_id VARCHAR, quantity VARCHAR, joint VARCHAR, dof VARCHAR, plane VARCHAR, "
                "reference VARCHAR, reference_output VARCHAR, rms DOUBLE, max_abs DOUBLE, mean_diff DOUBLE, corr DOUBLE, "
                "n_frames BIGINT, units VARCHAR, phase VARCHAR, ours_mean DOUBLE, reference_mean DOUBLE)")
    con.execute("CREATE TABLE capture_quality (capture_id VARCHAR, stage VARCHAR, status VARCHAR)")
    assert "has no validation rows" in validation.markdown(con, "nothing")
