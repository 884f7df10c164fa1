# The test profile: params.yaml with these keys replaced, so that tests/test_dag.py can
# run the whole DAG end to end in a few minutes (a copy of the project in a temp folder).
calibration:
  n_views: 12
localization:
  n_targets: 10
  sweep: {repeats: 1, distance_mm: [350, 650], angle_deg: [-15, 15], off_plane_mm: [0, 20]}
  noise_sweep: {noise_px: [0, 10, 20], n_seeds: 2}
  # the test profile's 2-iteration detector matches no berry: an explicit what-if noise stands in
  pixel_noise_px: 9.0
  picking_point_noise_px: 9.0
convert:
  n_examples: 1
synth:
  n_images: 12
synth2:
  limit: 6
  workers: 1
weight:
  limit_images: 40
  seeds: [0, 1]
  deep_seeds: 1
  rf: {n_estimators: 50, n_jobs: 2}
  pointnet: {epochs: 1, width: 8}
  cnn: {epochs: 1, width: 4}
  punnet: {label_g: 250.0, margin: 0.0, n_stream: 1000}
  benchmark_berries: 100
  fig2_berries: 1
detection:
  eval_max_images: 2
  bench_images: 1
  benchmark: {steps: 1, warmup: 0}
  profiles:
    cpu:
      max_iter: {dataset1: 2, dataset2: 2}   # fixed iterations instead of the time budget
      iter_factor: {R50-FPN: 1.0, X101: 1.0, X101-FPN: 1.0, RegNetY-400MF-FPN: 1.0}
      budget_s: {dataset1: null, dataset2: null}
      epochs: {sdi: 1}      # a real root in the test (tests/test_dag.py): a pass over its pictures, at least 2 steps
      min_iter: 2
      eval_points: 0
      dataset_opts: {dataset2: {INPUT.MIN_SIZE_TRAIN: [128], INPUT.MAX_SIZE_TRAIN: 160, INPUT.MIN_SIZE_TEST: 128, INPUT.MAX_SIZE_TEST: 160},
                     sdi: {INPUT.MIN_SIZE_TRAIN: [128], INPUT.MAX_SIZE_TRAIN: 176, INPUT.MIN_SIZE_TEST: 128, INPUT.MAX_SIZE_TEST: 176}}
      opts: {INPUT.MIN_SIZE_TRAIN: [128], INPUT.MAX_SIZE_TRAIN: 160, INPUT.MIN_SIZE_TEST: 128, INPUT.MAX_SIZE_TEST: 160,
             MODEL.RPN.POST_NMS_TOPK_TRAIN: 64, MODEL.RPN.POST_NMS_TOPK_TEST: 16, MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE: 16,
             MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS: [32, 32], SOLVER.WARMUP_ITERS: 1}
