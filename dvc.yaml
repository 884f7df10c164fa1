# strawberry-lab pipeline: each stage executes one notebook with papermill (its params.yaml
# section injected as `params`) and renders its report; `dvc repro` rebuilds what changed.
# Every stage depends on the src/lab files its notebook imports plus the runner
# (tests/test_dvc.py checks it: `python -m lab deps NOTEBOOK` lists them); out paths come
# from params.yaml, so `-S section.key=...` moves the declared out with the written one.
stages:
  synthesize_dataset1:
    cmd: python -m lab run-notebook notebooks/00_synthesize_dataset1.ipynb reports/00_synthesize_dataset1.html --section synth
    deps:
      - notebooks/00_synthesize_dataset1.ipynb
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/datasets
      - src/lab/draw.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/synth/__init__.py
      - src/lab/synth/dataset1
      - src/lab/templates
    params:
      - synth.seed
      - synth.out_dir
      - synth.metrics
      - synth.n_images
      - synth.berries_per_image
      - synth.clusters_per_image
      - synth.camera
      - synth.distance_m
      - synth.pitch_deg
      - synth.berry
      - synth.ripeness_p
      - synth.leaves
      - synth.depth_noise
      - synth.min_visible_px
      - synth.min_visible_fraction
      - synth.clip_m
      - synth.odepth_range_m
      - synth.pc_stride
      - synth.rgb_noise
      - synth.shading
    outs:
      - ${synth.out_dir}
      - reports/00_synthesize_dataset1.html
    metrics:
      - ${synth.metrics}:
          cache: false

  synthesize_dataset2:
    cmd: python -m lab run-notebook notebooks/00_synthesize_dataset2.ipynb reports/00_synthesize_dataset2.html --section synth2
    deps:
      - notebooks/00_synthesize_dataset2.ipynb
      - ${synth2.annotations}
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/datasets
      - src/lab/draw.py
      - src/lab/geometry.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/params.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/synth/__init__.py
      - src/lab/synth/dataset2
      - src/lab/templates
    params:
      - synth2.seed
      - synth2.annotations
      - synth2.out_dir
      - synth2.metrics
      - synth2.limit
      - synth2.illuminations
      - synth2.workers
      - synth2.png_compression
      - synth2.render
      - synth2.camera
      - synth2.light
    outs:
      - ${synth2.out_dir}
      - reports/00_synthesize_dataset2.html
    metrics:
      - ${synth2.metrics}:
          cache: false

  calibration:
    cmd: python -m lab run-notebook notebooks/01_calibration.ipynb reports/01_calibration.html --section calibration
    deps:
      - notebooks/01_calibration.ipynb
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/calibration.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/io.py
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/templates
    params:
      - calibration.seed
      - calibration.images
      - calibration.out_images
      - calibration.out_camera
      - calibration.metrics
      - calibration.pattern
      - calibration.square_mm
      - calibration.n_views
      - calibration.min_views
      - calibration.truth
      - calibration.render
    outs:
      - ${calibration.out_images}
      - ${calibration.out_camera}
      - reports/01_calibration.html
    metrics:
      - ${calibration.metrics}:
          cache: false

  convert:
    cmd: python -m lab run-notebook notebooks/02_dataset_conversion.ipynb reports/02_dataset_conversion.html --section convert
    deps:
      - notebooks/02_dataset_conversion.ipynb
      - ${convert.dataset1_root}
      - ${convert.dataset2_root}
      - ${convert.sdi_root}
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/conversion
      - src/lab/datasets
      - src/lab/draw.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/params.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/templates
    params:
      - convert.seed
      - convert.dataset1_root
      - convert.dataset2_root
      - convert.dataset2_images
      - convert.sdi_root
      - convert.label_min_iou
      - convert.label_disagreement
      - convert.out_dir
      - convert.metrics
      - convert.splits
      - convert.box_margin_px
      - convert.skip_bad
      - convert.n_examples
    outs:
      - ${convert.out_dir}
      - reports/02_dataset_conversion.html
    metrics:
      - ${convert.metrics}:
          cache: false

  detection:
    # one stage per model trained from scratch: detection.models in params.yaml says which backbone trains on which data set
    foreach: ${detection.models}
    do:
      cmd: >-
        python -m lab run-notebook notebooks/03_train_detector.ipynb
        reports/03_detectron2_${item.backbone}_${item.dataset}.html --section detection
        -p part train -p backbone ${item.backbone} -p dataset ${item.dataset}
      deps:
        - notebooks/03_train_detector.ipynb
        - configs
        - ${detection.coco_root}/${item.dataset}
        - data/synthetic/${item.dataset}
        - src/lab/__init__.py
        - src/lab/__main__.py
        - src/lab/camera.py
        - src/lab/config.py
        - src/lab/datasets
        - src/lab/detection
        - src/lab/draw.py
        - src/lab/geometry.py
        - src/lab/io.py
        - src/lab/masks.py
        - src/lab/papers.py
        - src/lab/params.py
        - src/lab/picking.py
        - src/lab/pipeline.py
        - src/lab/report.py
        - src/lab/schema.py
        - src/lab/templates
      params:
        - detection.seed
        - detection.num_threads
        - detection.backbone
        - detection.dataset
        - detection.init
        - detection.link_scratch
        - detection.part
        - detection.profile
        - detection.num_processes
        - detection.coco_root
        - detection.models_dir
        - detection.metrics_dir
        - detection.train_split
        - detection.val_split
        - detection.eval_split
        - detection.eval_max_images
        - detection.bench_images
        - detection.export_precision
        - detection.benchmark
        - detection.score_thresh
        - detection.match_iou
        - detection.iou_thrs
        - detection.kpt_sigmas_avg
        - detection.augment
        - detection.picking
        - robot.min_valid_px       # the evaluation's 3-D picking point: the robot's gates (lab.detection.evaluate.picking_rule_of_params)
        - robot.depth_range_m
        - detection.targets
        - detection.profiles.${detection.profile}
      outs:
        - ${detection.models_dir}/${item.backbone}_${item.dataset}
        - reports/03_detectron2_${item.backbone}_${item.dataset}.html
      metrics:
        - ${detection.metrics_dir}/03_detectron2_${item.backbone}_${item.dataset}.json:
            cache: false

  detection_chain:
    # the pretraining chain: one stage per detection.chain model, started from its backbone's model on the data
    # set it names (init), so it runs after that model's stage
    foreach: ${detection.chain}
    do:
      cmd: >-
        python -m lab run-notebook notebooks/03_train_detector.ipynb
        reports/03_detectron2_${item.backbone}_${item.dataset}.html --section detection
        -p part train -p backbone ${item.backbone} -p dataset ${item.dataset} -p init ${item.init}
      deps:
        - notebooks/03_train_detector.ipynb
        - configs
        - ${detection.coco_root}/${item.dataset}
        - data/synthetic/${item.dataset}
        - ${detection.models_dir}/${item.backbone}_${item.init}   # the model it starts from
        - src/lab/__init__.py
        - src/lab/__main__.py
        - src/lab/camera.py
        - src/lab/config.py
        - src/lab/datasets
        - src/lab/detection
        - src/lab/draw.py
        - src/lab/geometry.py
        - src/lab/io.py
        - src/lab/masks.py
        - src/lab/papers.py
        - src/lab/params.py
        - src/lab/picking.py
        - src/lab/pipeline.py
        - src/lab/report.py
        - src/lab/schema.py
        - src/lab/templates
      params:
        - detection.seed
        - detection.num_threads
        - detection.backbone
        - detection.dataset
        - detection.init
        - detection.link_scratch
        - detection.part
        - detection.profile
        - detection.num_processes
        - detection.coco_root
        - detection.models_dir
        - detection.metrics_dir
        - detection.train_split
        - detection.val_split
        - detection.eval_split
        - detection.eval_max_images
        - detection.bench_images
        - detection.export_precision
        - detection.benchmark
        - detection.score_thresh
        - detection.match_iou
        - detection.iou_thrs
        - detection.kpt_sigmas_avg
        - detection.augment
        - detection.picking
        - robot.min_valid_px       # the evaluation's 3-D picking point: the robot's gates (lab.detection.evaluate.picking_rule_of_params)
        - robot.depth_range_m
        - detection.targets
        - detection.profiles.${detection.profile}
      outs:
        - ${detection.models_dir}/${item.backbone}_${item.dataset}
        - reports/03_detectron2_${item.backbone}_${item.dataset}.html
      metrics:
        - ${detection.metrics_dir}/03_detectron2_${item.backbone}_${item.dataset}.json:
            cache: false

  detection_summary:
    cmd: >-
      python -m lab run-notebook notebooks/03_detectron2_backbones.ipynb
      reports/03_detectron2_backbones.html --section detection -p part summary
    deps:
      - notebooks/03_detectron2_backbones.ipynb
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/datasets
      - src/lab/detection
      - src/lab/draw.py
      - src/lab/geometry.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/picking.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/robot
      - src/lab/schema.py
      - src/lab/templates
      - ${detection.metrics_dir}/03_detectron2_R50-FPN_dataset1.json
      - ${detection.metrics_dir}/03_detectron2_X101-FPN_dataset1.json
      - ${detection.metrics_dir}/03_detectron2_R50-FPN_dataset2.json
      - ${detection.metrics_dir}/03_detectron2_RegNetY-400MF-FPN_dataset1.json
      - ${detection.metrics_dir}/03_detectron2_RegNetY-400MF-FPN_dataset2.json
      - ${robot.model}      # the serve benchmark's model: the robot's
      - ${detection.coco_root}/dataset1
      - ${synth.out_dir}
    params:
      - detection.metrics_dir
      - detection.models_dir
      - detection.coco_root
      - detection.eval_split
      - detection.bench_images
      - detection.targets
      - detection.picking   # the robot's dry run: the picking-depth rule
      - robot
    outs:
      - reports/03_detectron2_backbones.html
    metrics:
      - ${detection.metrics_dir}/03_detectron2_backbones.json:
          cache: false

  weight_ablation:
    cmd: python -m lab run-notebook notebooks/04_weight_ablation.ipynb reports/04_weight_ablation.html --section weight
    deps:
      - notebooks/04_weight_ablation.ipynb
      - ${weight.data_dir}
      - ${weight.predictions}
      - ${weight.predictions_images}
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/datasets
      - src/lab/geometry.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/templates
      - src/lab/weight
    params:
      - weight.seed
      - weight.data_dir
      - weight.camera
      - weight.masks
      - weight.predictions
      - weight.predictions_images
      - weight.match_iou
      - weight.score_min
      - weight.score_min_fallback
      - weight.e2e_min_berries
      - weight.limit_images
      - weight.n_jobs
      - weight.features
      - weight.revolution
      - weight.sweep
      - weight.end_to_end
      - weight.occluded_below
      - weight.seeds
      - weight.test_size
      - weight.methods
      - weight.rf
      - weight.svr
      - weight.deep_seeds
      - weight.pointnet
      - weight.cnn
      - weight.punnet
      - weight.benchmark_berries
      - weight.fig2_berries
      - weight.metrics
      - weight.plots
    outs:
      - reports/04_weight_ablation.html
      - ${weight.plots}:
          cache: false
    metrics:
      - ${weight.metrics}:
          cache: false

  localization:
    cmd: python -m lab run-notebook notebooks/05_localization_error.ipynb reports/05_localization_error.html --section localization
    deps:
      - notebooks/05_localization_error.ipynb
      - ${localization.camera_json}
      - ${localization.detector_metrics}   # the detector's measured errors (an out of detection@R50-FPN-dataset1)
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/geometry.py
      - src/lab/io.py
      - src/lab/localization
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/picking.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/templates
    params:
      - calibration.truth
      - localization.seed
      - localization.camera_json
      - localization.camera_truth
      - localization.metrics
      - localization.plots_dir
      - localization.n_targets
      - localization.distance_mm
      - localization.angle_deg
      - localization.angle_axis
      - localization.margin
      - localization.plane_camera
      - localization.rgbd_camera
      - localization.camera_mount
      - localization.errors
      - localization.detector_metrics
      - localization.detector_group
      - localization.detector_statistic
      - localization.pixel_noise_px
      - localization.picking_point_noise_px
      - localization.noise_sweep
      - localization.off_plane_mm
      - localization.berry
      - localization.depth
      - localization.picking_depth_window_px
      - localization.rgbd_inputs
      - localization.mask_head_resolution
      - localization.stem_offset_mm
      - synth.berry.peduncle_radius_mm   # the measured stem offset of (d) (stem_offset_mm: null)
      - detection.picking.depth_margin_ratio        # lab.picking.picking_point_3d's depth check, as the detector and robot use it
      - detection.picking.depth_quantiles
      - detection.picking.depth_axis_offset_ratio
      - localization.extrinsic_noise
      - localization.robot_noise_mm
      - localization.tolerance_mm
      - localization.sweep
    outs:
      - reports/05_localization_error.html
      - ${localization.plots_dir}:
          cache: false
    metrics:
      - ${localization.metrics}:
          cache: false

  sim_to_real:
    # every Dataset-2 model on the real StrawDI pictures of convert.sdi_root, then (issue 20) the real-picture
    # models of sim2real.models (fine-tuned from the renders) and the data-efficiency curve; without real
    # pictures (the default root holds only test.zip) it writes a "skipped" report and metrics
    cmd: python -m lab run-notebook notebooks/06_sim_to_real.ipynb reports/06_sim_to_real.html --section sim2real
    deps:
      - notebooks/06_sim_to_real.ipynb
      - configs
      - ${sim2real.coco_root}/${sim2real.real_dataset}
      - ${detection.models_dir}/R50-FPN_${sim2real.renders_dataset}
      - ${detection.models_dir}/RegNetY-400MF-FPN_${sim2real.renders_dataset}
      - ${detection.metrics_dir}/03_detectron2_R50-FPN_${sim2real.renders_dataset}.json
      - ${detection.metrics_dir}/03_detectron2_RegNetY-400MF-FPN_${sim2real.renders_dataset}.json
      - ${sim2real.renders_metrics}
      - ${synth2.annotations}                           # the pictures the renders are laid out from: left out of the real evaluation
      - ${detection.coco_root}/${sim2real.renders_dataset}   # the renders' val split (the render models' score thresholds)
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/camera.py
      - src/lab/config.py
      - src/lab/datasets
      - src/lab/detection
      - src/lab/draw.py
      - src/lab/geometry.py
      - src/lab/io.py
      - src/lab/masks.py
      - src/lab/papers.py
      - src/lab/params.py
      - src/lab/picking.py
      - src/lab/pipeline.py
      - src/lab/report.py
      - src/lab/schema.py
      - src/lab/synth/__init__.py
      - src/lab/synth/dataset2
      - src/lab/templates
    params:
      - sim2real.coco_root
      - sim2real.real_dataset
      - sim2real.renders_dataset
      - sim2real.backbones
      - sim2real.splits
      - sim2real.max_images
      - sim2real.n_examples
      - sim2real.results_dir
      - sim2real.metrics
      - sim2real.models
      - sim2real.curve
      - sim2real.renders_metrics
      - synth2.annotations
      - detection.seed
      - detection.num_threads
      - detection.init
      - detection.profile
      - detection.num_processes
      - detection.coco_root
      - detection.train_split
      - detection.val_split
      - detection.eval_split
      - detection.eval_max_images
      - detection.bench_images
      - detection.export_precision
      - detection.benchmark
      - detection.augment
      - detection.targets
      - detection.profiles.${detection.profile}
      - detection.models_dir
      - detection.metrics_dir
      - detection.score_thresh
      - detection.match_iou
      - detection.iou_thrs
      - detection.kpt_sigmas_avg
      - detection.picking
      - robot.min_valid_px
      - robot.depth_range_m
    outs:
      - ${sim2real.results_dir}:
          persist: true       # the curve's points, reused by a rerun whose point config is unchanged (curve_cache_key)
      - reports/06_sim_to_real.html
      - ${detection.models_dir}/R50-FPN_sdi         # sim2real.models (skipped.json without real pictures)
      - ${detection.models_dir}/RegNetY-400MF-FPN_sdi
    metrics:
      - ${sim2real.metrics}:
          cache: false
      - ${detection.metrics_dir}/03_detectron2_R50-FPN_sdi.json:
          cache: false
      - ${detection.metrics_dir}/03_detectron2_RegNetY-400MF-FPN_sdi.json:
          cache: false

  report:
    cmd: python -m lab index --reports reports --out reports/index.html
    deps:
      - src/lab/__init__.py
      - src/lab/__main__.py
      - src/lab/io.py
      - src/lab/papers.py      # every published figure of the paper-vs-lab table (imported where the index is built)
      - src/lab/report.py
      - src/lab/templates
      - reports/00_synthesize_dataset1.html
      - ${synth.metrics}
      - reports/00_synthesize_dataset2.html
      - ${synth2.metrics}
      - reports/02_dataset_conversion.html
      - ${convert.metrics}
      - reports/01_calibration.html
      - ${calibration.metrics}
      - reports/03_detectron2_backbones.html
      - ${detection.metrics_dir}/03_detectron2_backbones.json
      - reports/04_weight_ablation.html
      - ${weight.metrics}
      - reports/05_localization_error.html
      - ${localization.metrics}
      - reports/06_sim_to_real.html
      - ${sim2real.metrics}
    params:
      - detection.models       # the index reads which models the pipeline trains (a stale metrics file is left out)
      - detection.chain
    outs:
      - reports/index.html:
          cache: false

plots:
  - detection_total_loss:
      title: "Detectron-2 training loss of every backbone and data set (written by the detection stages)"
      template: linear
      x: iteration
      y_label: "total loss"
      y:
        data/models/R50-FPN_dataset1/losses.csv: total_loss
        data/models/X101-FPN_dataset1/losses.csv: total_loss
        data/models/RegNetY-400MF-FPN_dataset1/losses.csv: total_loss
        data/models/R50-FPN_dataset2/losses.csv: total_loss
        data/models/RegNetY-400MF-FPN_dataset2/losses.csv: total_loss
  - weight_pcw_curves:
      title: "PCW against tolerance for every weight estimator (P1 Fig. 3)"
      template: linear
      x: tolerance
      x_label: "tolerance |predicted - true| / true"
      y_label: "PCW (%)"
      y:
        reports/plots/04_weight_ablation/pcw_curves.csv: [revolution, revolution_rf, rf_p1_pca, rf_p1, svr_p1_pca, svr_p1, rf_p1_pca_dist_volume, pointnet, cnn, oracle]
  - localization_vs_distance:
      title: "Localization error against working distance (P2 Table 2 setting)"
      template: linear
      x: distance_mm
      y_label: "mean localization error (mm)"
      y:
        reports/plots/05_localization_error/vs_distance_mm.csv: [plane_box_centre, plane_picking_point, rgbd_mask_median, rgbd_picking_point]
  - localization_vs_angle:
      title: "Localization error against camera angle"
      template: linear
      x: angle_deg
      y_label: "mean localization error (mm)"
      y:
        reports/plots/05_localization_error/vs_angle_deg.csv: [plane_box_centre, plane_picking_point, rgbd_mask_median, rgbd_picking_point]
  - localization_vs_off_plane:
      title: "Localization error against the berry's distance from the vertical plane"
      template: linear
      x: off_plane_mm
      y_label: "mean localization error (mm)"
      y:
        reports/plots/05_localization_error/vs_off_plane_mm.csv: [plane_box_centre, plane_picking_point, rgbd_mask_median, rgbd_picking_point]
  - localization_vs_noise:
      title: "Localization error against the detection error (sd per axis, px of P2's camera); P2: 4.23 mm"
      template: linear
      x: noise_px
      y_label: "mean localization error (mm)"
      y:
        reports/plots/05_localization_error/vs_noise_px.csv: [plane_box_centre, plane_picking_point, rgbd_mask_median, rgbd_picking_point]
  - detection_learning_curve_bbox:
      title: "Learning curve, box AP50 on val against iterations, every detection model (learning_curve.json of each model)"
      template: linear
      x: iteration
      y_label: "box AP50 (%)"
      y:
        data/models/R50-FPN_dataset1/learning_curve.json: bbox/AP50
        data/models/X101-FPN_dataset1/learning_curve.json: bbox/AP50
        data/models/RegNetY-400MF-FPN_dataset1/learning_curve.json: bbox/AP50
        data/models/R50-FPN_dataset2/learning_curve.json: bbox/AP50
        data/models/RegNetY-400MF-FPN_dataset2/learning_curve.json: bbox/AP50
  - detection_learning_curve_segm:
      title: "Learning curve, segm AP50 on val against iterations, every detection model (learning_curve.json of each model)"
      template: linear
      x: iteration
      y_label: "segm AP50 (%)"
      y:
        data/models/R50-FPN_dataset1/learning_curve.json: segm/AP50
        data/models/X101-FPN_dataset1/learning_curve.json: segm/AP50
        data/models/RegNetY-400MF-FPN_dataset1/learning_curve.json: segm/AP50
        data/models/R50-FPN_dataset2/learning_curve.json: segm/AP50
        data/models/RegNetY-400MF-FPN_dataset2/learning_curve.json: segm/AP50
  - detection_learning_curve_keypoints:
      title: "Learning curve, key-point AP50 on val against iterations, every detection model (learning_curve.json of each model)"
      template: linear
      x: iteration
      y_label: "key-point AP50 (%)"
      y:
        data/models/R50-FPN_dataset1/learning_curve.json: keypoints/AP50
        data/models/X101-FPN_dataset1/learning_curve.json: keypoints/AP50
        data/models/RegNetY-400MF-FPN_dataset1/learning_curve.json: keypoints/AP50
        data/models/R50-FPN_dataset2/learning_curve.json: keypoints/AP50
        data/models/RegNetY-400MF-FPN_dataset2/learning_curve.json: keypoints/AP50
  - weight_noise_sweep_keypoint_px:
      title: "Weight PCW under key-point noise (px): solid of revolution and its Random Forest correction (lab.report.weight_noise_sweep_rows)"
      template: linear
      x: keypoint_px
      x_label: "key-point noise (px)"
      y_label: "PCW (%)"
      y:
        reports/plots/04_weight_ablation/noise_sweep_keypoint_px.csv: [revolution_pcw20, revolution_pcw05, revolution_rf_pcw20, revolution_rf_pcw05]
  - weight_noise_sweep_mask_px:
      title: "Weight PCW under mask erosion (-) / dilation (+) (px): solid of revolution and its Random Forest correction (lab.report.weight_noise_sweep_rows)"
      template: linear
      x: mask_px
      x_label: "mask erosion (-) / dilation (+) (px)"
      y_label: "PCW (%)"
      y:
        reports/plots/04_weight_ablation/noise_sweep_mask_px.csv: [revolution_pcw20, revolution_pcw05, revolution_rf_pcw20, revolution_rf_pcw05]
  - sim_to_real_data_efficiency:
      title: "Data efficiency: real test box mAP@0.5 against real training pictures, from scratch and from the renders (lab.report.data_efficiency_rows)"
      template: linear
      x: n_real_pictures
      x_label: "real training pictures"
      y_label: "box mAP@0.5 (%)"
      y:
        data/sim2real/data_efficiency.csv: [R50-FPN_renders_only, R50-FPN_scratch, R50-FPN_from_renders, RegNetY-400MF-FPN_renders_only, RegNetY-400MF-FPN_scratch, RegNetY-400MF-FPN_from_renders]
