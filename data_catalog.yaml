# deeplo data catalog: every dataset path and parameter lives here.
# Relative paths are resolved against this file's folder (against the working
# directory when pipe reads the copy built into the package); any value can be
# overridden on the command line. Select another catalog with
# `pipe --catalog FILE` or DEEPLO_CATALOG=FILE.

kitti:
  raw_root: data/kitti/dataset        # the KITTI odometry `dataset` folder (sequences/, poses/)
  sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10"]
  splits:                             # the paper: train on 00-08, test on 09-10, no validation split
    train: ["00", "01", "02", "03", "04", "05", "06", "07", "08"]
    test: ["09", "10"]
  sensor: velodyne_hdl64e
  projection:                         # DeepLO eq. 1; degrees
    fov_h: 360
    fov_up: 2
    fov_down: 24
    res_h: 0.5
    res_v: 0.5
    width: 720
    height: 52
  normals:                            # NICP-style covariance normals
    window_rows: 5
    window_cols: 7
    range_gate: 0.5                   # metres: neighbours farther in range are discarded
    min_neighbours: 6
  store:
    url: out/kitti.zarr               # any fsspec URL (s3://bucket/kitti.zarr, ...)
    codec:
      name: quantized                 # quantized (int16 + zstd) or lossless (float32 + zstd)
      vertex_step: 0.00390625         # 1/256 m: vertex error <= 1.95 mm, range +-128 m (points beyond: dropped, counted);
                                      # 120-240 m sensors (Ouster, Hesai): 1/128 (+-256 m, <= 3.9 mm) or lossless
                                      # normals as float16 (error < 0.03 deg)
      compressor: lz4                 # blosc lz4: 0.2 ms to encode a map (zstd-3: 1.8 ms) for 20% more bytes
      level: 5
    frames_per_block: 32              # frames one worker task writes (and marks done) at once
    sharded: false                    # one file per frame and array (fastest local reads); true packs a
                                      # block into one shard file, for object stores (s3://...)

oxford:
  raw_root: data/robotcar             # holds one folder per traversal, ROOT/<datetime>/ (lms_front/, gps/ins.csv)
  traversals: ["2015-02-03-08-45-10", "2015-03-10-14-18-10", "2014-05-14-13-50-20", "2014-05-14-13-59-05",
               "2014-06-23-15-41-25", "2014-06-25-16-22-15"]
  splits:                             # the paper's traversals (no validation split)
    train: ["2015-02-03-08-45-10", "2015-03-10-14-18-10"]         # Long
    test: ["2014-05-14-13-50-20",     # Alternate
           "2014-05-14-13-59-05",     # Alternate, reverse
           "2014-06-23-15-41-25",     # Alternate
           "2014-06-25-16-22-15"]     # Short
  types:                              # the paper's traversal types (Table II), recorded in each store group
    "2015-02-03-08-45-10": Long
    "2015-03-10-14-18-10": Long
    "2014-05-14-13-50-20": Alternate
    "2014-05-14-13-59-05": Alternate (reverse)
    "2014-06-23-15-41-25": Alternate
    "2014-06-25-16-22-15": Short
  sensor: lms_front                   # the push-broom LMS-151 whose scans are accumulated
  extrinsics: null                    # folder of SDK extrinsics (<sensor>.txt, ins.txt); null: the copies in deeplo
  submaps:                            # metres of path length; centres spaced by a truncated normal
    half_length: 40                   # the paper's 80 m submaps
    spacing_mean: 1.5
    spacing_sigma: 0.25
    spacing_min: 1.0
    spacing_max: 2.0
    min_scan_spacing: 0.05            # scans advancing less (at rest) are dropped
    seed: 0                           # same seed, same submaps
  ins:                                # scans whose pose draws on other INS rows are dropped (and counted)
    max_gap_us: 100000                # 5 periods of the 50 Hz INS
    good_statuses: ["INS_SOLUTION_GOOD"]
  # A submap spans +-40 m around its centre and -70..+35 deg of elevation (road below the car, facades
  # above), so KITTI's +2/-24 deg keeps only ~76% of its points. Share of submap points inside the
  # image at 720 columns, measured on generated traversals (pipe make-sample; 3 seeds, 300 m each):
  #   +2/-24 at 0.5 deg (52 rows) 76%   +20/-40 at 0.5 (120 rows) 94%   +20/-44 at 1.0 (64 rows) 94.2-94.6%
  #   +28/-36 at 1.0 deg (64 rows) 95.4-95.6%   +30/-60 at 1.5 (60 rows) 98%   +40/-60 at 1.0 (100 rows) 99%
  # Chosen: +28/-36 deg at 1 deg, 64 rows: the best share of the 64-row options; what it loses is mostly
  # the road within ~2 m of the centre. A finer 0.5 deg (128 rows) fills fewer pixels (36% vs 45%).
  projection:
    fov_h: 360                        # a submap surrounds its centre: ahead and behind
    fov_up: 28
    fov_down: 36
    res_h: 0.5
    res_v: 1.0
    width: 720
    height: 64
  normals:                            # as for KITTI (the network is transferred from KITTI weights)
    window_rows: 5
    window_cols: 7
    range_gate: 0.5
    min_neighbours: 6
  store:
    url: out/oxford.zarr
    codec:
      name: quantized                 # submap vertices stay within +-64 m, inside the int16 range (+-128 m)
      vertex_step: 0.00390625
      compressor: lz4
      level: 5
    frames_per_block: 32              # submaps one worker task writes (and marks done) at once
    sharded: false

sample:                               # `pipe make-sample` defaults
  out: sample_data
  kitti_frames: 120
  robotcar_length_m: 300              # metres of driving in the RobotCar-format traversal (0: none)
  seed: 0

recipes:                              # `pipe train --recipe NAME`; every command-line flag overrides a recipe's value;
                                      # the keys are `pipe train`'s settings (`pipe train --help`), unset ones keep their defaults
  deeplo: {}                          # deeplo's network and losses with the paper's optimiser and schedule: the settings'
                                      # defaults and `pipe train`'s recipe (docs/paper-recipe.md lists how it departs from the paper)
  paper:                              # the paper's method (docs/paper-recipe.md: each choice where the paper is silent)
    validity: false                   # FeatNets' input: the vertex and normal maps of the two frames, nothing else
    difference: false
    match_columns: 0
    heads: shared                     # the sum of the two features into PoseNet's translation and quaternion heads
    norm: batch                       # the paper names no normalisation: BatchNorm, as the ResNet blocks it builds on
    normal_norm: ""
    wrap: false                       # the paper names no padding: zero padding, the convolutions' default
    align: false
    align_far: 0.0
    align_level: false
    align_turn: false
    width: 32
    blocks: [1, 1, 1, 1]
    feature: 1024
    hidden: 512
    vertex_scale: 10.0                # metres per input unit (the paper names no input scaling)
    rotation_loss: euler              # L1 on translation and on Euler angles
    icp_truncate: false               # the point-to-plane mean over the associations within the gate, as the paper writes it
    icp_kernel: l1                    # the residuals themselves (L1)
    max_distance: 1.0
    fov_loss: step                    # the Heaviside count as written (no gradient)
    geometry: false
    warmup_steps: 20                  # the 20-step pull towards 1 m forward, unsupervised from scratch
    skip: 1
    lr: 1.0e-4                        # Adam, betas 0.9/0.99, weight decay 1e-5, lr 1e-4 x0.5 every 20 epochs
    betas: [0.9, 0.99]
    weight_decay: 1.0e-5
    schedule: step
    lr_step_epochs: 20
    lr_gamma: 0.5
    lr_warmup_steps: 0
    loss_weight_lr: null              # the loss weights learn with the network's optimiser and rate
    amp: false                        # fp32
    reverse: false
    mirror: false
    yaw_deg: 0.0
    turn_deg: 0.0
    scale: 0.0
  quick:                              # short CPU budgets (the demo, the generalisation check): about 1000 steps
    lr: 3.0e-4
    schedule: cosine
    lr_warmup_steps: 50
    mirror: true
    align: true                       # frame t+1 turned by the best whole-column match first (docs/method.md)
    align_far: 20.0                   # that match on pixels beyond 20 m, weighted towards ahead and behind
    align_motion: 3.0                 # those pixels first moved by the best forward step up to +-3 m (docs/method.md)
    align_columns: 24                 # turns of up to 12 deg tried (sharp corners between submaps)
    align_forward: true               # and the network sees frame t from the best step ahead, predicting the rest (docs/method.md)
    align_level: true                 # and frame t+1 tilted onto frame t's ground: roll and pitch (docs/method.md)
    align_turn: true                  # the rotation is the alignment's alone; the network predicts the translation
    plane_step: true                  # then a point-to-plane step, its pixels weighted by a small network (docs/method.md)
    skip: 2                           # pairs (t, t+k), k = 1..2: the same scene with 1-2x the motion
    sup:
      geometry: true                  # supervised pairs also train on the unsupervised loss
    uns:                              # from scratch the steps start within millimetres, where L1's minimum lies off:
      icp_kernel: geman-mcclure       # the ICP residuals through a 2 cm Geman-McClure kernel
      icp_bilinear: true              # against the blend of four pixels (docs/method.md)
    finetune:                         # runs from a checkpoint (--init-from)
      lr_warmup_steps: 0              # no ramp: a short fine-tune would spend most of its steps in it
      icp_kernel: l1                  # another domain's network starts centimetres off: L1's wider basin
      icp_bilinear: false
