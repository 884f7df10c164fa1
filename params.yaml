# strawberry-lab parameters: one section per stage; dvc.lock records every value a
# result came from. Change one with `dvc exp run -S section.key=value`.

# The cameras of the lab, each written once and referenced below with a YAML alias; a
# path one stage writes and another reads is written once too (&name ... *name).
cameras:
  # a measured RealSense D435i colour stream, 640x480 (depth aligned to it): Dataset-1's camera
  d435i: &d435i {fx: 612.41, fy: 610.65, cx: 314.25, cy: 237.78, width: 640, height: 480}

synth:
  seed: 2022
  out_dir: &dataset1 data/synthetic/dataset1
  metrics: reports/metrics/00_synthesize_dataset1.json
  n_images: 300
  berries_per_image: [4, 8]
  clusters_per_image: [1, 2]
  # a measured D435 colour stream, 640x480 (depth is aligned to it)
  camera: *d435i
  distance_m: [0.25, 0.6]          # berry centres from the camera (depth)
  pitch_deg: [0.0, 25.0]           # camera looking down by this much
  berry:
    length_mm: [25.0, 50.0]        # calyx to tip
    width_ratio: [0.8, 1.05]       # max diameter / length
    shape_a: [0.3, 0.5]            # profile exponent at the calyx (0.5 round, lower: broad shoulders)
    shape_b: [0.5, 1.0]            # profile exponent at the tip (0.5 round, 1 conical)
    density_g_cm3: {mean: 0.95, sd: 0.04, min: 0.80, max: 1.10}   # truncated normal, per berry
    picking_point_mm: [8.0, 15.0]  # picking point this far up the peduncle from the calyx
    peduncle_radius_mm: [1.0, 1.6]
  ripeness_p: {unripe: 0.30, semi_ripe: 0.15, nearly_ripe: 0.15, ripe: 0.28, over_ripe: 0.12}
  leaves: {front: [1, 4], back: [4, 10], background_m: [0.9, 1.6]}
  # D435i depth model: sigma_z = z^2 s / (f B) (Intel, "Tuning depth cameras for best
  # performance", D400 series); focal_px null = the colour fx (depth aligned to colour)
  depth_noise:
    subpixel: 0.08
    baseline_m: 0.05
    focal_px: null
    unit_mm: 1.0
    min_range_m: 0.2
    max_range_m: 3.0
    stereo_shadow: true
    edge_jump_m: 0.02
    edge_hole_p: 0.5
    specular_threshold: 0.55
    specular_hole_p: 0.7
    dropout_p: 0.002
  min_visible_px: 60               # a berry is annotated when this much of it shows ...
  min_visible_fraction: 0.15       # ... and this fraction of its un-occluded silhouette
  clip_m: 0.7                      # bgremoved.png and pc.ply keep depth <= clip_m
  odepth_range_m: [0.2, 1.6]
  pc_stride: 2
  rgb_noise: 2.0                   # sensor noise, grey levels
  shading:                         # the renderer's materials: Lambert + Blinn-Phong (lab.synth.dataset1.render)
    ambient: 0.45                  # share of the light every surface gets
    flesh:                         # per ripeness stage: albedo (0-1 RGB) before / after the ripening front, specular strength
      unripe: {pale: [0.66, 0.80, 0.50], red: [0.80, 0.05, 0.07], ks: 0.25}
      semi_ripe: {pale: [0.90, 0.88, 0.72], red: [0.80, 0.05, 0.07], ks: 0.35}
      nearly_ripe: {pale: [0.92, 0.85, 0.70], red: [0.80, 0.05, 0.07], ks: 0.5}
      ripe: {pale: [0.92, 0.85, 0.70], red: [0.80, 0.05, 0.07], ks: 0.65}
      over_ripe: {pale: [0.92, 0.85, 0.70], red: [0.40, 0.02, 0.05], ks: 0.35}
    flesh_shininess: 45.0          # Blinn-Phong exponent of the flesh
    achene_on_red: [0.85, 0.7, 0.25]   # achene albedo on ripe flesh (yellowish)
    achene_on_pale: [0.55, 0.65, 0.35] # ... and on pale flesh (green)
    leaf: {ks: 0.12, shininess: 12.0}  # leaf albedo: drawn per leaf
    stem: {rgb: [0.30, 0.45, 0.18], ks: 0.05, shininess: 20.0}       # truss stems
    calyx: {rgb: [0.18, 0.42, 0.12], ks: 0.1, shininess: 15.0}       # sepals
    peduncle: {rgb: [0.32, 0.50, 0.20], ks: 0.08, shininess: 15.0}
    mulch_rgb: [0.06, 0.06, 0.07]      # background plane albedo: plastic mulch ...
    foliage_rgb: [0.10, 0.22, 0.08]    # ... or distant foliage

synth2:
  # semi-synthetic Dataset-2: real StrawDI layouts (CC-BY-NC-SA, see the README there)
  # rendered as pictures at P2's three illumination levels (lab.synth.dataset2)
  seed: 2022
  annotations: &sdi_test data/raw/sdi_keypoints/test.zip
  out_dir: &dataset2 data/synthetic/dataset2
  metrics: &synth2_metrics reports/metrics/00_synthesize_dataset2.json
  limit: null                      # number of source images (null = all 200)
  illuminations: [normal, low, high]
  workers: 2                       # processes
  png_compression: 1               # zlib level (Huffman-only strategy)
  render:                          # domain randomisation: one draw per picture / object in each range
    n_leaves: [3, 7]               # the plant's leaves behind the berries, grown from the berries' crowns
    leaf_length_px: [110, 240]     # leaflet length
    leaf_value: [95, 150]          # leaf albedo, HSV value
    leaf_saturation: [120, 185]    # leaf albedo, HSV saturation
    leaf_sheen: [40, 110]          # specular cuticle of the leaves, grey levels
    mulch_grey: [95, 135]          # grey plastic mulch albedo
    mulch_reflection: [60, 140]    # sunlit reflections on its folds
    mulch_tint: [0.98, 1.0, 1.06]  # RGB factors: the film's grey has a cool cast
    mulch_grain: 12.0              # per-pixel grain of the plastic (std, grey levels)
    dust_density: 0.004            # dust specks per mulch pixel
    n_streaks: [2, 8]              # dirt / dried-water streaks on the mulch
    n_drops: [0, 12]               # water drops on the mulch
    ripeness_pluckable: [0.8, 1.0]     # 0 green, 0.35 white, 0.65 blush, 1 red
    ripeness_unpluckable: [0.0, 0.7]
    shoulder_paleness: [0.0, 0.5]  # ripeness lost at the shoulders, under the calyx
    achene_spacing: 0.13           # achene pitch / berry width
    n_speculars: [4, 12]           # small highlights per 1,000 berry pixels
    sepals: [6, 10]
    peduncle_width_px: [2.0, 6.0]
    occluder_margin_px: 3.0        # an occluding leaf overlaps the hidden part by this much
    hidden_point_radius_px: 6.0    # an occluded key-point is covered this far around
    flesh_stops:                   # the flesh along the ripening continuum, display RGB under a neutral sun, interpolated linearly
      - {ripeness: 0.0, rgb: [165.0, 190.0, 72.0]}    # green
      - {ripeness: 0.35, rgb: [240.0, 230.0, 155.0]}  # white
      - {ripeness: 0.65, rgb: [252.0, 160.0, 118.0]}  # blush
      - {ripeness: 1.0, rgb: [255.0, 70.0, 84.0]}     # red
  camera:
    background_defocus_px: [0.0, 0.5]  # Gaussian sigma, mulch and back leaves (behind the focus)
    berry_defocus_px: [0.0, 0.4]   # Gaussian sigma, the whole picture (the berries' plane)
    motion_blur_px: [0.0, 2.0]     # linear motion-blur length
    jpeg_quality: [80, 95]
  light:                           # exposure to a mean luma, white balance T, colour matrix, noise
    normal: {target_luma: 115.0, jitter: 0.06, temperature_k: [5000.0, 6000.0], saturation: 1.22, noise_sigma: 3.0, shot_noise: 4.0}
    low: {target_luma: 62.0, jitter: 0.1, temperature_k: [3800.0, 4800.0], saturation: 1.1, noise_sigma: 4.0, shot_noise: 4.0}
    high: {target_luma: 165.0, jitter: 0.06, temperature_k: [6000.0, 7000.0], saturation: 1.22, noise_sigma: 2.0, shot_noise: 4.0}

calibration:
  seed: 2022
  # where the photos come from: "synthetic" renders them from `truth` below;
  # any other value is a folder of real chessboard photos
  images: synthetic
  out_images: data/calibration/images      # rendered photos (synthetic source only)
  out_camera: &camera_json data/calibration/camera.json
  metrics: reports/metrics/01_calibration.json
  pattern: [9, 6]          # inner corners (columns, rows)
  square_mm: 25.0
  n_views: 25
  min_views: 10
  # the ground truth the synthetic photos are rendered from: a published camera, named here
  # (DVC tracks the name) and written once in lab.papers.CAMERAS (P2's Table 1; src/lab/papers.py
  # is a dep of the stages that read it, so a change of its numbers reruns them too)
  truth: p2_table1
  render:
    distance_m: [0.35, 0.7]       # board centre distance from the camera
    tilt_deg: 35.0                # max rotation about the board's x and y axes
    roll_deg: 25.0                # max rotation about the optical axis
    blur_sigma_px: [0.5, 1.1]     # Gaussian optical blur, drawn per view
    noise_sigma: 2.0              # sensor noise, grey levels (0-255)
    gain: [0.6, 1.25]             # global exposure, drawn per view
    vignetting: 0.25              # brightness fall-off at the image corners
    texture_px_per_square: 64     # the board texture the rays sample, pixels per square
    margin_squares: 1.0           # white border around the printed board, in squares

convert:
  seed: 2022
  # roots: switching to the real data is a change of these paths only
  dataset1_root: *dataset1        # P1 Dataset-1 layout (<stem>_rgb.png, <stem>.json, ...); real: the Dyson folder
  dataset2_root: *dataset2        # StrawDI layout: json/ (+ img/), or a StrawDI_Db1 root with <split>/{img,label,json}
  dataset2_images: null                         # null: the images lie under dataset2_root
  # the real StrawDI_Db1 root: per split <split>/img/N.png, <split>/label/N.png and the imanlab
  # JSONs as <split>/json/ or <split>.zip; a split without img/ is read as annotations only.
  # The default holds only the published test.zip (no pictures): set your StrawDI_Db1 root here
  sdi_root: data/raw/sdi_keypoints
  label_min_iou: 0.3                            # label level k+1 vs annotation k's JSON polygon (mean 0.90)
  # below it (4 of the 300 published val/test pictures, IoU 0.23-0.30): polygon = keep the berry with its
  # JSON polygon as the mask, drop = leave it out, error = stop (or skip the file with skip_bad); counted and listed
  label_disagreement: polygon
  out_dir: &coco data/coco
  metrics: reports/metrics/02_dataset_conversion.json
  splits: {train: 0.8, val: 0.1, test: 0.1}     # seeded by picture where no split folders exist
  box_margin_px: 1.0                            # boxes hold [k - m, k + m] of every annotated key-point
  skip_bad: false                               # true: skip and list bad annotation files instead of failing
  n_examples: 2                                 # drawn examples per data set

detection:
  seed: 2022
  num_threads: 2             # torch intra-op threads (0: torch's default); fixed, so two runs match
  backbone: R50-FPN          # a key of lab.detection.BACKBONES (dvc's foreach sets it per stage)
  dataset: dataset1          # dataset1 (synthetic RGB-D), dataset2 (semi-synthetic, 3 lights) or sdi (real StrawDI_Db1)
  init: scratch              # scratch, or the data set of an earlier model of the same backbone (the chain): start from <models_dir>/<backbone>_<init>
  part: train                # train: one model; summary: Table III etc. across all models
  # the models the pipeline trains from scratch (one dvc stage each: detection@<name>): P1's R50-FPN and X101-FPN
  # and the robot's RegNetY-400MF-FPN on Dataset-1 (Table III), at the same training time each (profiles.cpu.budget_s).
  # P1's X101 (C4) is left to the paper profile: at ~7 s a step on 2 cores it reached box mAP@0.5 0.0 in the time
  # the cpu profile gives a model (issue 29); add `X101_dataset1: {backbone: X101, dataset: dataset1}` to train it
  models:
    R50-FPN_dataset1: {backbone: R50-FPN, dataset: dataset1}
    X101-FPN_dataset1: {backbone: X101-FPN, dataset: dataset1}
    RegNetY-400MF-FPN_dataset1: {backbone: RegNetY-400MF-FPN, dataset: dataset1}
  # the pretraining chain (dvc stage detection_chain@<name>, after the model it starts from): each Dataset-2 model
  # starts from its backbone's Dataset-1 model; the real-picture models (sim2real.models) from these
  chain:
    R50-FPN_dataset2: {backbone: R50-FPN, dataset: dataset2, init: dataset1}
    RegNetY-400MF-FPN_dataset2: {backbone: RegNetY-400MF-FPN, dataset: dataset2, init: dataset1}
  link_scratch: true         # each chain model's stage also trains its twin from scratch on the same budget (the link's worth, `link` in its metrics)
  profile: cpu               # a key of `profiles`
  num_processes: 1           # > 1: training as N processes through torch.distributed (gloo on a CPU, NCCL on GPUs; lab.detection.distributed)
  coco_root: *coco
  models_dir: data/models            # -> data/models/<backbone>_<dataset>/
  metrics_dir: reports/metrics       # -> 03_detectron2_<backbone>_<dataset>.json
  train_split: train
  val_split: val             # the learning curve (profiles.<p>.eval_points), the best checkpoint, the score threshold (held out of train when empty)
  eval_split: test
  eval_max_images: 0         # 0 = the whole eval split
  bench_images: 3            # inference ms/image measured on this many images
  export_precision: f32      # OpenVINO precision of exported: always when no same-run choice was made (auto measures f32 and bf16: exported/choice.json)
  benchmark:                 # training step timed three ways side by side (lab.detection.benchmark)
    steps: 2                 # timed steps per variant (after warmup), interleaved
    warmup: 1
    baseline_opts:           # the cpu profile before it was profiled (run in fp32, NCHW)
      MODEL.FPN.OUT_CHANNELS: 256
      MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS: [128, 128, 128, 128]
  score_thresh: 0.5          # P1 / P2's confidence threshold (p2); p2_operating and the robot use the val-chosen one (operating_point.json)
  match_iou: 0.5             # mask IoU for a prediction to match a berry (P2's view, picking errors)
  iou_thrs: [0.5, 0.7, 0.9]  # P1 Table III
  kpt_sigmas_avg: [0.5, 0.3, 0.1]   # key-point AP averaged over OKS with these sigmas (P1)
  augment:                   # training photometric augmentation (P2 Table 5 robustness); [] turns one off
    brightness: [0.7, 1.3]   # RandomBrightness range
    contrast: [0.8, 1.2]     # RandomContrast range
  picking:                   # picking geometry of a predicted berry (lab.picking)
    keypoint_visible_thresh: 0.02   # a key-point counts as seen above this heat-map score
    offset_ratio: 0.25       # unseen picking point: this fraction of top->bottom above the top
    depth_half_window_px: 2  # depth of a key-point: median of a (2w+1)^2 window
    depth_margin_ratio: 0.5  # picking depth kept within the berry's depth range +- this x berry length (lab.picking.picking_point_3d)
    depth_quantiles: [0.25, 0.75]   # the berry's depth range: these quantiles of its mask's (else box's) valid depths
    depth_axis_offset_ratio: 0.3    # else the berry's: near surface + this x length (val split: picking z - near, median 0.28)
    top_fallback_thresh: null       # picking key-point score below this: the berry's mask / box top instead (null: off; issue 30)
    # an unseen picking key-point (score <= keypoint_visible_thresh): its top + axis estimate (true) or where the
    # heat-map puts it (false). Chosen on val (R50-FPN, Dataset-1 val predictions, the robot's rule): kept, mean 3-D
    # error 14.8 mm, p95 29.8, 21 % over 20 mm; estimated, 19.9 / 45.0 / 38 % (the visibility flag is unchanged)
    estimate_unseen: false
  targets:                   # what the cpu profile aims at on the 2-core lab machine (issue 11; lab.detection.targets)
    model: R50-FPN_dataset1  # the model the per-metric targets below apply to, whole test split
    metrics:                 # a metric path in its metrics file, >= or <=, the target
      - {metric: table3.keypoints.pluckable.AP50, op: ">=", target: 85.0}        # P1's averaged OKS
      - {metric: coco_sigmas.keypoints.pluckable.AP50, op: ">=", target: 60.0}   # COCO-style sigmas
      - {metric: table3.segm.pluckable.AP50, op: ">=", target: 85.0}
      - {metric: box_map50, op: ">=", target: 90.0}
      - {metric: picking.pluckable.pick_err_px_median, op: "<=", target: 6.0}
      - {metric: p2.all.pluckable_precision, op: ">=", target: 0.8}
      - {metric: p2.all.pluckable_recall, op: ">=", target: 0.8}
      - {metric: benchmark.speedup_vs_fp32, op: ">=", target: 3.0}   # 3x on AMX, 2x on AVX2 (issue 21)
    robot_model: RegNetY-400MF-FPN_dataset1   # issue 21: the robot's CPU-sized backbone
    robot_metrics:
      - {metric: benchmark.exported_speedup, op: ">=", target: 1.5}   # OpenVINO vs PyTorch forward, same run
    relative:                    # the robot backbone within 3 points of R50-FPN on Dataset-1
      - {model: RegNetY-400MF-FPN_dataset1, reference: R50-FPN_dataset1, metric: box_map50, points: 3.0}
      - {model: RegNetY-400MF-FPN_dataset1, reference: R50-FPN_dataset1, metric: table3.segm.pluckable.AP50, points: 3.0}
    serve_total_ms: 150.0        # frame -> robot targets per 640x480 frame (<= 100 on the AMX Xeon, <= 150 on the EPYC)
    all_models_box_map50: 50.0   # every model: box mAP@0.5 at least this
    train_total_s: 1800.0        # all the trainings + evaluations within this many seconds
  profiles:
    cpu:                     # every model + evaluations on the 2-core lab machines (issue 29: equal training time)
      # Table III compares backbones at the same training time per data set: iterations = budget_s / the step
      # measured on this machine at the start of each training (lab.detection.runner.probe_step_s), so the
      # comparison holds on every CPU; the real pictures (sdi) by epochs over however many there are
      max_iter: {}
      iter_factor: {}
      budget_s: {dataset1: 240, dataset2: 150}   # seconds of training per model (4.0 / 2.5 min)
      epochs: {sdi: 8}         # passes over the real train split (100 pictures, batch 2: 400 iterations) ...
      min_iter: 60             # ... at least this many iterations (N = 10 real pictures: 60)
      steps: [0.8]
      base_lr: {R50-FPN: 0.0025, X101: 0.0005, X101-FPN: 0.0025, RegNetY-400MF-FPN: 0.0025}   # X101 (C4) diverged at 1e-3
      opts:
        INPUT.MIN_SIZE_TRAIN: [320]
        INPUT.MAX_SIZE_TRAIN: 448
        INPUT.MIN_SIZE_TEST: 320
        INPUT.MAX_SIZE_TEST: 448
        SOLVER.WARMUP_ITERS: 50
        MODEL.FPN.OUT_CHANNELS: 128      # FPN + RPN convolutions 4x cheaper than the zoo's 256
        MODEL.RPN.PRE_NMS_TOPK_TRAIN: 1000
        MODEL.RPN.POST_NMS_TOPK_TRAIN: 256
        MODEL.RPN.PRE_NMS_TOPK_TEST: 500
        MODEL.RPN.POST_NMS_TOPK_TEST: 100
        MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE: 32
        MODEL.ROI_HEADS.POSITIVE_FRACTION: 0.25
        TEST.DETECTIONS_PER_IMAGE: 20
        MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS: [128, 128]
        MODEL.ROI_MASK_HEAD.NUM_CONV: 2
        MODEL.ROI_MASK_HEAD.CONV_DIM: 128
        MODEL.ROI_BOX_HEAD.NUM_CONV: 2
        MODEL.ROI_BOX_HEAD.CONV_DIM: 128
        MODEL.ROI_BOX_HEAD.FC_DIM: 512
        MODEL.ROI_BOX_HEAD.POOLER_SAMPLING_RATIO: 2        # fixed ROIAlign cost per ROI
        MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO: 2
        MODEL.ROI_KEYPOINT_HEAD.POOLER_SAMPLING_RATIO: 2
      backbone_opts:
        X101: {MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE: 16, MODEL.RPN.POST_NMS_TOPK_TEST: 50,   # C4: res5 runs per ROI
               SOLVER.WARMUP_ITERS: 20}
      dataset_opts:            # Dataset-2's berries are small in 1008 x 756 pictures: a larger input
        dataset2: {INPUT.MIN_SIZE_TRAIN: [400], INPUT.MAX_SIZE_TRAIN: 544, INPUT.MIN_SIZE_TEST: 400, INPUT.MAX_SIZE_TEST: 544}
        # the real 1008 x 756 StrawDI pictures at Dataset-2's input (533 x 400), truth as label-mask RLE
        sdi: {INPUT.MIN_SIZE_TRAIN: [400], INPUT.MAX_SIZE_TRAIN: 544, INPUT.MIN_SIZE_TEST: 400, INPUT.MAX_SIZE_TEST: 544,
              INPUT.MASK_FORMAT: bitmask}
      precision: auto          # bf16 autocast where the CPU has AVX-512-BF16 / AMX, else fp32
      memory_format: auto      # channels_last where it measured faster (with bf16), else NCHW (issue 21)
      eval_points: 5           # val box / mask / key-point AP at 5 points of the schedule (the last at its end): the learning curve
      patience: 2              # stop after 2 val evaluations without a better val box AP50; the best checkpoint is the one kept
      val_max_images: 20       # those evaluations on the first 20 val pictures
    paper:                   # P1's schedule, full heads, for a GPU
      max_iter: {dataset1: 2200, dataset2: 20000, sdi: 20000}
      iter_factor: {R50-FPN: 1.0, X101: 1.0, X101-FPN: 1.0, RegNetY-400MF-FPN: 1.0}
      budget_s: {}
      epochs: {}
      min_iter: 1
      steps: [0.75, 0.9]
      base_lr: {R50-FPN: 0.0025, X101: 0.0025, X101-FPN: 0.0025, RegNetY-400MF-FPN: 0.0025}
      opts:
        SOLVER.IMS_PER_BATCH: 4
        SOLVER.WARMUP_ITERS: 200
        DATALOADER.NUM_WORKERS: 4
      backbone_opts: {}        # no per-backbone changes
      dataset_opts:
        sdi: {INPUT.MASK_FORMAT: bitmask}   # label-mask RLE truth
      precision: auto          # CUDA AMP on a GPU (bf16 autocast on a CPU that has it)
      memory_format: auto
      eval_points: 5
      patience: 0              # P1's whole schedule; the best val checkpoint is still the one kept
      val_max_images: 0

sim2real:
  # every Dataset-2 model (trained on the renders) scored on the real StrawDI pictures of
  # convert.sdi_root; skipped (with a note on how to turn it on) while that root has no pictures
  coco_root: *coco
  real_dataset: sdi                # the conversion's real data set (every split of convert.sdi_root)
  renders_dataset: dataset2        # the models' training data: <detection.models_dir>/<backbone>_dataset2
  backbones: [R50-FPN, RegNetY-400MF-FPN]   # the models trained on Dataset-2 (detection.models)
  splits: [test, val]              # the first with pictures the renders never saw wins (their layouts: synth2.annotations, dropped)
  max_images: 0                    # 0 = the whole real split
  n_examples: 2                    # real pictures drawn with the predictions of each model
  results_dir: data/sim2real       # each model's COCO results on the real split (skipped.json when skipped)
  metrics: reports/metrics/06_sim_to_real.json
  # issue 20: trainings on the real pictures (only when convert.sdi_root holds a train split with pictures)
  models:                          # trained here, metrics as the detection stage's: <metrics_dir>/03_detectron2_<name>.json
    # the end of the pretraining chain: each backbone's Dataset-2 model (itself started from Dataset-1), fine-tuned
    # on the real train split by epochs (profiles.<p>.epochs.sdi), best val checkpoint, val-chosen threshold
    R50-FPN_sdi: {backbone: R50-FPN, dataset: sdi, init: dataset2}                       # P1's backbone
    RegNetY-400MF-FPN_sdi: {backbone: RegNetY-400MF-FPN, dataset: sdi, init: dataset2}   # the robot's (robot.model can name it)
  curve:                           # the data-efficiency curve on the real pictures the renders never saw (lab.detection.sim_to_real)
    backbones: [R50-FPN, RegNetY-400MF-FPN]
    sizes: [10, 30, 100]           # nested seeded subsets of the real train split (10 in 30 in 100), then all of it
    seed: 2022
    # each point on detection.profiles.<p>'s real-picture schedule (epochs.sdi over its N pictures, min_iter at least,
    # early stopping on val, the best val checkpoint): with 100 real training pictures (N = 10 / 30 / all) the cpu
    # profile gives 60 / 120 / 400 iterations per start and backbone, and N = all from the renders is the sdi model
    eval_split: test
    eval_max_images: 0             # 0 = the whole real test split (its render layouts dropped)
  renders_metrics: *synth2_metrics  # stage 00's Dataset-2 metrics: the renders' photo statistics (domain-gap table)

weight:
  seed: 2022
  data_dir: *dataset1
  # fallback intrinsics when a _truth.json has none (the synth camera)
  camera: *d435i
  # masks from the ground truth ("gt") or the detection stage's predicted instances ("pred")
  masks: gt
  # with masks: pred, the detection stage's COCO results on its eval split, and the COCO
  # file whose image ids they use (the eval split is capped by detection.eval_max_images)
  predictions: data/models/R50-FPN_dataset1/inference/coco_instances_results.json
  predictions_images: data/coco/dataset1/test.json
  match_iou: 0.5                 # predicted mask <-> true berry, for the weight label
  score_min: 0.5
  score_min_fallback: 0.3        # end to end: when fewer than e2e_min_berries berries match at score_min (weak model)
  e2e_min_berries: 20
  limit_images: 0                # 0 = all images
  n_jobs: 2
  features:
    gate_k: 3.0                  # depth gate: |z - median| <= max(k * 1.4826 MAD, gate_min_m)
    gate_min_m: 0.03
    max_points: 128              # subsample (half silhouette, half interior) before SOR / hull
    sor_neighbors: 16            # Open3D statistical outlier removal (0 = off)
    sor_std: 3.0
    min_points: 20               # fewer valid points: the berry is skipped (counted)
    rim: axis                    # mirror plane at the solid of revolution's axis depth ("axis"), or the rim_quantile of silhouette ("edge") / all ("all") depths
    rim_quantile: 0.95
    hist_range: [200, 700]       # 12-bin depth histogram over a fixed metric range, mm ("berry": the berry's own min..max)
    hist_points: all             # histogram of all the gated mask depths ("all") or of the cleaned <= max_points cloud ("cloud")
    occlusion_step_mm: 10.0      # occluded_border: share of the mask border with a surface this much nearer just outside (a leaf / berry in front)
    pn_points: 256               # points per cloud for PointNet
    crop_px: 96                  # fixed pixel window for the two-stream CNN (keeps apparent size)
    cnn_px: 48
  revolution:                    # solid of revolution about the top -> bottom key-point axis (lab.weight.revolution)
    slice_px: 1.5                # slice width along the axis, px (>= 1.42, a pixel's footprint at 45 deg)
    axis_refit: 0                # re-fits of the axis to the mask (0: the annotated key-points' axis; a re-fit drifts on occluded berries)
    end_margin_px: 3.0           # slices run this far past the key-points
    radius: hull                 # per slice the wider side of the axis, slices hidden on both sides bridged by the concave envelope
    tilt: false                  # no lean fitted from the depth (overshoots on self-occluded berries)
  sweep:
    keypoint_px: [0, 2, 5, 10]   # key-point noise, sd per axis, px
    axis_refit: 1                # with noisy key-points the axis is re-fitted to the mask (exact ones: revolution.axis_refit)
    mask_px: [-2, -1, 1, 2]      # mask erosion (< 0) / dilation (> 0), px
  end_to_end:                    # camera-only (detector mask + key-points + depth + intrinsics), lab.weight.camera_only
    refine: true                 # the 28x28 mask cut / grown to the berry's depth blob
    grow_px: 2
    depth_front: 0.7             # depth range about the core's median, in apparent radii (front / back) ...
    depth_back: 1.0
    noise_mm: 4.0                # ... widened by the depth noise
    hole_px: 1                   # depth holes of the coarse mask next to the blob (the berry's rim) join it
    keypoints: true              # the predicted top / bottom key-points when they agree with the mask, else the mask's axis
    kp_max_angle_deg: 20.0
    kp_min_span: 0.7
    kp_max_out_px: 3.0
    occluded_border_min: 0.05    # occluded_border at least this: something in front hides part of the berry (camera cue) ...
    kp_occluded_out_px: 3.0      # ... and its key-points may lie this far outside the visible mask (a hidden end; 25 px measured: PCW@0.05 -1.4 points, @0.2 +0)
    axis_refit: 1                # re-fits of a trusted key-point axis to the mask (a predicted axis off the midline inflates the wider side)
  occluded_below: 0.95           # report split by the true visible fraction
  seeds: [0, 1, 2, 3, 4]
  test_size: 0.3
  methods: [revolution, revolution_rf, revolution_nokp, rf_revolution_cues, rf_p1_pca_revolution, rf_p1_pca, rf_p1, svr_p1_pca, svr_p1, rf_p1_pca_dist, rf_p1_pca_volume, rf_p1_pca_dist_volume, pointnet, cnn, oracle]
  rf: {n_estimators: 300, max_depth: null, min_samples_leaf: 1, max_features: 1.0, n_jobs: 2}
  svr: {C: 10.0, epsilon: 0.05, gamma: scale}
  deep_seeds: 2                  # pointnet / cnn run on the first 2 splits only (CPU budget; null: all)
  pointnet: {epochs: 8, width: 16, batch_size: 64, lr: 0.002, weight_decay: 0.0001, scale_m: 0.03, translate: 0.1, rotate: true, threads: 2}
  cnn: {epochs: 5, width: 8, batch_size: 64, lr: 0.002, weight_decay: 0.0001, threads: 2}
  punnet: {label_g: 250.0, margin: 0.0, n_stream: 5000}
  benchmark_berries: 500
  fig2_berries: 3
  metrics: reports/metrics/04_weight_ablation.json
  plots: reports/plots/04_weight_ablation

localization:
  seed: 2022
  camera_json: *camera_json   # recovered K + distortion (calibration stage)
  camera_truth: null          # null: the camera calibration.truth names (the K the photos were rendered with); else fx fy cx cy width height k1 k2 p1 p2 k3
  metrics: reports/metrics/05_localization_error.json
  plots_dir: reports/plots/05_localization_error
  n_targets: 50               # targets per configuration (P2: 50)
  distance_mm: [350, 650]     # working distance, camera centre to plane (uniform range)
  angle_deg: [-15, 15]        # camera angle (uniform range)
  angle_axis: z               # z: turned about the vertical, x: tilted up/down
  margin: 0.15                # keep targets this fraction of the half field of view from the edge
  plane_camera: p2            # p2: calibration camera; d435i: the plane hypothesis on the RGB-D camera
  rgbd_camera: *d435i
  camera_mount: {translation_mm: [0.0, 0.0, 400.0], rotation_deg: [0.0, 0.0, 0.0]}  # camera in the robot base
  errors:                     # each error source on/off
    pixel_noise: true
    calibration: true
    off_plane: false          # false: berries exactly on the plane (P2's hypothesis holds)
    depth_noise: true
    extrinsics: false
  # detection error: the detection stage's measured errors (= ${detection.metrics_dir}/03_detectron2_<backbone>_<dataset>.json),
  # carried to P2's camera as an angle (px / focal length), as a per-axis sd of a 2-D Gaussian
  detector_metrics: reports/metrics/03_detectron2_R50-FPN_dataset1.json
  detector_group: pluckable   # picking.<group> of that file: all | pluckable | unpluckable | visible | occluded
  detector_statistic: rms     # rms | mean | median of the Euclidean error (Rayleigh: rms = sd sqrt 2)
  pixel_noise_px: null        # what-if override: box-centre error, sd per axis, px of P2's camera (null: measured)
  picking_point_noise_px: null  # what-if override: picking-point error, likewise (null: measured)
  noise_sweep:                # Table 2 against the detection error; P2's 4.23 mm solved from it
    noise_px: [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30]   # sd per axis, px of P2's camera
    n_seeds: 20               # independent sets of n_targets targets (the implied noise: mean +- std over them)
  off_plane_mm: {dist: normal, mean: 10.0, sd: 15.0}   # berry centre off the plane, + towards the camera
  berry: {radius_mm: [12.0, 18.0], stem_gap_mm: 10.0, stem_above_mm: 30.0, stem_radius_mm: 1.5, background_mm: 80.0}
  depth: {subpixel: 0.08, baseline_mm: 50.0, quant_mm: 1.0, focal_px: null}   # sigma_z = z^2 s / (f B)
  picking_depth_window_px: 5  # nearest depth within +-this many px of the picking point
  # what RGB-D methods (c), (d) read (issue 24): camera = a detector's mask (below), a measured
  # stem offset and the picking depth checked against the berry's (lab.picking); annotated = the ray-cast mask
  # and the true stem radius where the ray hit the peduncle (the stage before issue 24; the
  # report shows both)
  rgbd_inputs: camera
  mask_head_resolution: 28    # Mask R-CNN's mask: 28 x 28 over the box (Detectron-2 ROI_MASK_HEAD: 14 px pooler, x2 deconv), pasted bilinearly, > 0.5
  stem_offset_mm: null        # picking depth = peduncle front + this; null: median of synth.berry.peduncle_radius_mm (Dataset-1's peduncles)
  # (the camera-only (d) checks its depth with lab.picking.picking_point_3d and detection.picking's depth_* values)
  extrinsic_noise: {translation_mm: 1.0, rotation_deg: 0.2}   # hand-eye error, sd per axis
  robot_noise_mm: 1.5         # arm positioning error (Table 4), sd per axis
  tolerance_mm: 8.0           # success: error within this (P2: 46 of 50)
  sweep:
    repeats: 4
    distance_mm: [350, 400, 450, 500, 550, 600, 650]
    angle_deg: [-15, -10, -5, 0, 5, 10, 15]
    off_plane_mm: [-20, -10, 0, 5, 10, 15, 20, 30, 40, 50]

robot:
  # `python -m lab serve`: XML-RPC target server for a UR arm (lab.robot, robot/pick_strawberries.script)
  host: 127.0.0.1                # 0.0.0.0 to listen on the robot's network
  port: 50000                    # never 29999 / 30001-30004 (the controller's own ports; refused)
  max_request_bytes: 65536       # larger request bodies get HTTP 413
  connection_timeout_s: 60.0     # idle keep-alive connections are closed after this
  request_timeout_s: 5.0         # a request (first byte to last) must arrive within this; the handler's work is not cut
  max_connections: 100           # concurrent connections; more are answered HTTP 503 (backlog 1024)
  lease_s: 120.0                 # a claimed target returns to the queue after this without a report
  log: data/robot/pick_log.jsonl # pick log (JSON Lines, append-only): replayed on restart, same frames only
  # a trained model folder (lab.detection) or "annotations" (dry run). Default: the robot's CPU-sized
  # backbone trained on Dataset-1 (its OpenVINO export runs when present: lab.detection.export)
  model: data/models/RegNetY-400MF-FPN_dataset1
  frames: *dataset1  # a Dataset-1 folder, a folder of pictures, or camera:N (OpenCV device N)
  # intrinsics, exactly one of camera / camera_json (the other null): camera is fx fy cx cy
  # width height of a rectified stream (here: the D435i's, as synth.camera), camera_json a
  # camera.json with K and distortion (the one the calibration stage writes)
  camera: *d435i
  camera_json: null
  # camera pose in the robot base frame, p_base = R p_cam + T, exactly one of extrinsics /
  # extrinsics_file (the other null): extrinsics is R 3x3 (or a rotation vector, rad) and
  # T metres; extrinsics_file a YAML/JSON file holding R and T. Example rig: camera 0.45 m
  # above the base, looking along base +x.
  extrinsics:
    R: [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    T: [0.05, 0.0, 0.45]
  extrinsics_file: null
  classes: [pluckable]           # only these classes become targets
  min_score: null               # null: the model's score threshold chosen on val (<model>/operating_point.json); or a number
  require_visible: true          # skip berries whose picking point is occluded
  depth_window_px: 2             # median of valid depth in a (2w+1)^2 window at the picking point
  depth_range_m: [0.10, 2.0]     # depth outside this counts as a hole
  min_valid_px: 13               # fewer valid pixels of the (2w+1)^2 = 25 depth window: berry skipped
  approach: berry                # tool z: detector's approach axis (else view ray) | view
  approach_offset_m: 0.08        # approach pose = picking point - offset * approach axis
  duplicate_distance_m: 0.02     # a target this close to one already accepted is skipped
  envelope:                      # workspace safety envelope, base frame, metres
    box_min: [0.15, -0.45, 0.05]
    box_max: [0.80, 0.45, 0.85]
    min_distance_m: 0.20         # from the base origin (also rules out the all-zero sentinel)
    max_distance_m: 0.85         # UR5e reach; null disables
  # fsync of the pick log: every (each record is on disk before its call is answered; a power
  # cut loses nothing answered) | clean (only on a clean stop: faster, a power cut may lose the tail)
  log_fsync: every
