# The numbers the reference paper prints, as reference data for `python -m geo_transfer.results SWEEP --paper`.
#
#   A. Kaya, I. Bilik, I. Stainvas, "A Comparative Study of Vision Transformers and CNNs for Few-Shot Rigid
#   Transformation and Fundamental Matrix Estimation", arXiv 2510.04794v1; the HTML rendering of its LaTeX:
#   https://arxiv.org/html/2510.04794v1
#
# One entry per table, keyed by the table's LaTeX label:
#   measures     what the table reports, in words
#   caption      the paper's caption, where it has been copied (null: not copied)
#   checked      true once every value below has been compared, digit by digit, with the paper's text
#   provenance   where the values were taken from
#   where        the setting every cell of the table shares, as columns of the tidy run table (runs.csv):
#                a value selects the runs that have it, null selects the runs where the column is empty
#   per_size     true: the paper's training size is not recorded here; cells are compared at every size
#                the sweep has
#   metrics      per value key of the cells: the paper's name, the column of ours it is compared with
#                (`test_<metric>` of metrics.json, or `params`), the unit, the factor that turns ours into
#                the paper's unit (`scale`), and why that column is the paper's quantity
#   layout       `list` (one row per cell) or `grid` (rows and columns from two keys of the cells, in the
#                orders given: the encoder ablation's inputs x features)
#   cells        one per position of the table: `row` (the row's label as printed), the columns that pick
#                our runs of it (e.g. `backbone`), or `baseline` (a baseline of metrics.json, compared through
#                `<baseline>_<metric>`), or `counterpart: false` (no method of geo_transfer computes it);
#                then one value per metric key, a string exactly as printed (its last digit sets the rounding),
#                or null where the value has not been entered.
#
# Not entered yet (the paper prints them; their labels and values are still to be copied from its text): the
# rigid results per training size (Imagenette, 4048 / 1048 / 256 / 64 pairs), the KITTI and FlyingThings3D
# results per size (SED and AD), the cross-domain results and the freezing study. Values read off a plotted
# curve are not facts and do not belong here.

tables:

  tab:prev:
    measures: >-
      Test SED on KITTI stereo pairs at the largest training size (2166 pairs): the seven backbones, fine-tuned,
      beside earlier methods
    caption: null
    checked: false
    provenance: >-
      Entered from a reading of the paper; not yet compared with its text. Compare every value with the table
      in the paper before citing it, then set checked: true.
    where:
      task: fmatrix
      data: kitti
      pairing: stereo
      n_train: 2166            # the authors' ratio 0.2 gives 2166 pairs (their log 1977510_kitti_orig_0.2_frozen_0_head.out
                               # @ 16655345f0f8bb28130fa8ad863f359d57ade28d: "train size: 2166")
      source: null             # in-domain: not initialised from another data set's checkpoint
      zero_shot: false
      pretrained: true
      freeze_blocks: 0
      frozen: false
      finetune: full
      inputs: both             # the paper's encoder: both feature maps, the conv features
      features: conv
    metrics:
      sed:
        paper: SED
        column: test_sed_pooled
        unit: px² (squared symmetric epipolar distance, pixels of the 224 × 224 network input)
        why: >-
          the authors' SED: the squared symmetric epipolar distance averaged over the points of each test batch,
          then over batches (the authors' FunMatrix.py, update_epoch_stats; docs/protocol.md, SED / AD aggregation).
          geo_transfer's `sed` averages per pair instead and is not the paper's number
    layout: list
    cells:
      - {row: CLIP-ViT-B/32, backbone: clip_vitb32, sed: "0.19"}
      - {row: CLIP-ViT-B/16, backbone: clip_vitb16, sed: "0.17"}
      - {row: ResNet-152, backbone: resnet152, sed: "0.43"}
      - {row: DINO-ViT-B/16, backbone: dino_vitb16, sed: "0.14"}
      - {row: EfficientNetV2-M, backbone: efficientnetv2_m, sed: "0.24"}
      - {row: CLIP-RN50x4, backbone: clip_rn50x4, sed: "0.24"}
      - {row: CLIP-RN101, backbone: clip_rn101, sed: "0.26"}
      # SIFT + RANSAC as geo_transfer runs it (on the 224 × 224 crops); whether the paper's ran on the crops or at
      # full resolution (our `sift_ransac_full`) is not recorded here
      - {row: SIFT+RANSAC, baseline: sift_ransac, sed: "10.88"}
      - {row: DeepF, counterpart: false, sed: "118.66"}
      - {row: OA, counterpart: false, sed: "0.72"}
      - {row: RoMa, counterpart: false, sed: "0.116"}

  tab:ablation:
    measures: >-
      Encoder ablation on the rigid task with CLIP-ViT-B/32: test shift error (px) and angle error (deg) for
      each of the 4 × 4 combinations of the encoder's inputs (rows) and the features its head reads (columns)
    caption: null
    checked: false
    provenance: >-
      The layout (4 inputs × 4 features, shift and angle per cell) is the paper's; its 32 values have not been
      entered yet. Copy them from the paper's text, each into its cell, then set checked: true.
    where:
      task: rigid
      data: imagenette
      pairing: null
      backbone: clip_vitb32
      source: null
      zero_shot: false
      pretrained: true
      freeze_blocks: 0
      frozen: false
      finetune: full
    per_size: true             # the training size of the paper's ablation is not recorded here
                               # (experiment=ablation runs data.n=1048, our choice)
    metrics:
      shift:
        paper: shift error (px)
        column: test_shift_l2_px
        unit: px (Euclidean norm of the shift error, pixels of the 224 × 224 network input)
        why: the rigid task's shift error; geo_transfer reports the mean Euclidean norm of the 2D shift error
      angle:
        paper: angle error (deg)
        column: test_angle_mae_deg
        unit: degrees (mean absolute rotation error)
        why: the rigid task's rotation error
    layout: grid
    rows: {key: inputs, order: [both, transformed, both_hadamard, hadamard]}
    columns: {key: features, order: [conv, spatial, gap, cls]}
    cells:
      - {inputs: both, features: conv, shift: null, angle: null}
      - {inputs: both, features: spatial, shift: null, angle: null}
      - {inputs: both, features: gap, shift: null, angle: null}
      - {inputs: both, features: cls, shift: null, angle: null}
      - {inputs: transformed, features: conv, shift: null, angle: null}
      - {inputs: transformed, features: spatial, shift: null, angle: null}
      - {inputs: transformed, features: gap, shift: null, angle: null}
      - {inputs: transformed, features: cls, shift: null, angle: null}
      - {inputs: both_hadamard, features: conv, shift: null, angle: null}
      - {inputs: both_hadamard, features: spatial, shift: null, angle: null}
      - {inputs: both_hadamard, features: gap, shift: null, angle: null}
      - {inputs: both_hadamard, features: cls, shift: null, angle: null}
      - {inputs: hadamard, features: conv, shift: null, angle: null}
      - {inputs: hadamard, features: spatial, shift: null, angle: null}
      - {inputs: hadamard, features: gap, shift: null, angle: null}
      - {inputs: hadamard, features: cls, shift: null, angle: null}

  tab:models:
    measures: Parameters of each pretrained backbone, in millions
    caption: null
    checked: false
    provenance: >-
      Entered from a reading of the paper's Table 1; not yet compared with its text. The same values are the
      registry's `paper_params` (geo_transfer/models/backbones/registry.py); a test keeps the two equal.
    where: {}
    metrics:
      params:
        paper: parameters (M)
        column: params
        unit: millions of parameters
        scale: 1.0e-6
        why: >-
          every parameter of the pretrained tower as released, heads included (ImageNet classifier, CLIP attention
          pool / projection), counted on the built model
    layout: list
    cells:
      - {row: ResNet-152, backbone: resnet152, params: "60"}
      - {row: EfficientNetV2-M, backbone: efficientnetv2_m, params: "54.1"}
      - {row: CLIP-RN101, backbone: clip_rn101, params: "56.4"}
      - {row: CLIP-RN50x4, backbone: clip_rn50x4, params: "87.2"}
      - {row: CLIP-ViT-B/32, backbone: clip_vitb32, params: "88.2"}
      - {row: CLIP-ViT-B/16, backbone: clip_vitb16, params: "86.5"}
      - {row: DINO-ViT-B/16, backbone: dino_vitb16, params: "85.8"}
