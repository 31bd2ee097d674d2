"""Trajectory evaluation: the KITTI devkit metric (`kitti_metric`), ATE / RPE (`ate_rpe`, after `umeyama` alignment),
the tutorial's metrics (`rpg`), Table I / II reports (`report`), PNG plots (`plots`), trajectory files
(`trajectory_io`, `trajectories`) and the scoring of several methods at once (`methods`, `traversals`).

Typical use, one sequence of KITTI camera-frame poses::

    from deeplo.evaluate.report import evaluate_sequence
    from deeplo.evaluate.trajectory_io import read_kitti_poses

    gt, _ = read_kitti_poses("poses/09.txt")
    pred, frames = read_kitti_poses("results/09.txt")
    result = evaluate_sequence(gt, pred, frames, alignment="se3")
    result.to_dict()  # t_rel (%), r_rel (deg/100 m), ATE, RPE, per-length errors

and one stamped (TUM) trajectory as the Oxford protocol scores it::

    from deeplo.evaluate.rpg import evaluate_trajectory
    from deeplo.evaluate.trajectory_io import read_tum_poses

    result = evaluate_trajectory(*read_tum_poses("est.txt"), *read_tum_poses("gt.txt"), alignment="se3")
    result.ate, result.to_dict()  # ATE RMSE (m); absolute and relative error statistics
"""
