# The numbers the reference paper prints, as reference data for `python -m geo_transfer.results SWEEP --paper`.
#
#   A. Kaya, I. Bilik, I. Stainvas, "A Comparative Study of Vision Transformers and CNNs for Few-Shot Rigid
#   Transformation and Fundamental Matrix Estimation", arXiv 2510.04794v1; its LaTeX source is
#   ../shared/paper/paper.tex beside the project (the HTML rendering: https://arxiv.org/html/2510.04794v1)
#
# One entry per table, keyed by the table's LaTeX label:
#   measures     what the table reports, in words
#   header       the paper's heading row, cell by cell, as printed
#   checked      true once every value below has been compared, digit by digit, with the paper's text
#   provenance   where the values were taken from
#   where        the setting every cell of the table shares, as columns of the tidy run table (runs.csv):
#                a value selects the runs that have it, null selects the runs where the column is empty
#   paper_n_train  the pairs the paper's runs trained on, where `where` selects the size by something both
#                protocols share (KITTI: the authors' data ratio); printed beside the pairs our runs had
#   per_size     true: the paper's training size is not recorded here; cells are compared at every size
#                the sweep has
#   metrics      per value key of the cells: the paper's name, the column of ours it is compared with
#                (`test_<metric>` of metrics.json, or `params`), the unit, the factor that turns ours into
#                the paper's unit (`scale`), and why that column is the paper's quantity
#   layout       `list` (one row per cell, in the paper's reading order: a table of several label / value
#                column pairs is read pair by pair, top to bottom) or `grid` (rows and columns from two keys of
#                the cells, in the paper's order; `rows.labels` are the row labels as printed, the header after
#                its first cell the column labels: the encoder ablation's inputs x features)
#   cells        one per position of the table: `row` (the row's label as printed), the columns that pick
#                our runs of it (e.g. `backbone`), or `baseline` (a baseline of metrics.json, compared through
#                `<baseline>_<metric>`), or `counterpart: false` (no method of geo_transfer computes it);
#                `note` (optional) why that is its counterpart, or why it has none; then one value per metric
#                key, a string exactly as printed without its unit (its last digit sets the rounding), or null
#                where the value has not been entered.
#
# tests/test_paper_tex.py reads the three tables from the paper's LaTeX source (../shared/paper/paper.tex) and
# fails when a heading, label or value here differs from it (the captions are the paper's words, not copied
# here: `measures` says in ours what each table reports). The paper's other results (per training
# size, cross-domain, freezing) are figures only; a value read off a plotted curve is not a fact and does not
# belong here.

tables:

  tab:models:
    measures: Parameters of each pretrained backbone, in millions
    header: [Model, "# Params", Dataset, Training Task]
    checked: true
    provenance: >-
      Entered from the paper's LaTeX source (Table 1, column # Params, printed as 60M ... 85.8M); the same values
      are the registry's `paper_params` (geo_transfer/models/backbones/registry.py), a test keeps the two equal.
    where: {}
    metrics:
      params:
        paper: "# Params"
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
      - {row: CLIP-ResNet-101, backbone: clip_rn101, params: "56.4"}
      - {row: CLIP-ResNet-50X4, backbone: clip_rn50x4, params: "87.2"}
      - {row: CLIP-ViT-B/32, backbone: clip_vitb32, params: "88.2"}
      - {row: CLIP-ViT-B/16, backbone: clip_vitb16, params: "86.5"}
      - {row: DINO-ViT-B/16, backbone: dino_vitb16, params: "85.8"}

  tab:prev:
    measures: >-
      Test SED on KITTI stereo pairs at the largest training size (the authors' data ratio 0.2): the seven
      backbones, fine-tuned, beside earlier methods
    header: [Previous Methods, SED, Our Models, SED]
    checked: true
    provenance: >-
      Entered from the paper's LaTeX source (its comparison with alternative approaches), read as printed: the
      column pair Previous Methods / SED top to bottom, then Our Models / SED.
    where:
      task: fmatrix
      data: kitti
      pairing: stereo
      ratio: 0.2               # the largest size under both protocols: data.ratio, the authors' SEQ_RATIOS axis
                               # (params.py @ 0b6c12fb); the pairs it gives depend on the pool (paper_n_train)
      source: null             # in-domain: not initialised from another data set's checkpoint
      zero_shot: false
      pretrained: true
      freeze_blocks: 0
      frozen: false
      finetune: full
      inputs: both             # the paper's encoder: both feature maps, the conv features
      features: conv
    paper_n_train: 2166        # the authors' pool after their bad-frame removal, at ratio 0.2: "train size: 2166"
                               # (1977510_kitti_orig_0.2_frozen_0_head.out @ 16655345f0f8bb28130fa8ad863f359d57ade28d);
                               # every frame of sequences 00, 02, 03, 05 (ours) gives 2552 at ratio 0.2
    metrics:
      sed:
        paper: SED
        column: test_sed_pooled
        unit: px² (squared symmetric epipolar distance, pixels of the 224 × 224 network input)
        why: >-
          the authors' SED: the squared symmetric epipolar distance averaged over the points of each test batch,
          then over batches (the authors' FunMatrix.py, update_epoch_stats and average_batch, untrimmed:
          TRIM_PTS = False in params.py @ 0b6c12fb and @ 6a766cfb; docs/protocol.md, SED / AD aggregation).
          geo_transfer's `sed` averages per pair instead and is not the paper's number
    layout: list
    cells:
      - {row: DeepF, counterpart: false, sed: "118.66"}
      - row: SIFT + RANSAC
        counterpart: false
        note: >-
          quoted, like DeepF and OA, from the earlier work the paper compares with, in that work's setting (no *:
          not the paper's training scheme); the paper's own run of SIFT + RANSAC is the next row
        sed: "10.88"
      - row: SIFT + RANSAC *
        baseline: sift_ransac
        note: >-
          the caption marks with * the method run under the paper's training scheme: its KITTI pairs, its 224 × 224
          crops, its test points. Our `sift_ransac` estimates on exactly those crops and is scored on the same
          points as the models; `sift_ransac_full` (full-resolution images) is the conventional setting, not this row
        sed: "6.82"
      - {row: OA, counterpart: false, sed: "0.72"}
      - {row: RoMa, counterpart: false, sed: "0.116"}
      - {row: CLIP-ViT-B/32, backbone: clip_vitb32, sed: "0.19"}
      - {row: CLIP-ViT-B/16, backbone: clip_vitb16, sed: "0.17"}
      - {row: Resnet-152, backbone: resnet152, sed: "0.43"}
      - {row: DINO-ViT-B/16, backbone: dino_vitb16, sed: "0.14"}
      - {row: EfficientNetV2-M, backbone: efficientnetv2_m, sed: "0.24"}
      - {row: CLIP-RES-50X4, backbone: clip_rn50x4, sed: "0.24"}
      - {row: CLIP-RES-101, backbone: clip_rn101, sed: "0.26"}

  tab:ablation:
    measures: >-
      Encoder ablation on the rigid task with CLIP-ViT-B/32: test shift error (px) and angle error (deg) for
      each of the 4 × 4 combinations of the encoder's inputs (rows) and the features its head reads (columns)
    header: [Method, Spatial patches, GAP, Convolution, CLS]
    checked: true
    provenance: >-
      Entered from the paper's LaTeX source (the feature-extraction ablation of its appendix), each cell T / R
      into shift / angle.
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
    per_size: true             # the paper does not state the ablation's training size
                               # (experiment=ablation runs data.n=1048, our choice)
    metrics:
      shift:
        paper: shift error (px)
        column: test_shift_l2_px
        unit: px (Euclidean norm of the shift error, pixels of the 224 × 224 network input)
        why: the caption's T, the rigid task's shift error; geo_transfer reports the mean Euclidean norm of the 2D shift error
      angle:
        paper: angle error (deg)
        column: test_angle_mae_deg
        unit: degrees (mean absolute rotation error)
        why: the caption's R, the rigid task's rotation error
    layout: grid
    rows:
      key: inputs
      order: [both_hadamard, both, transformed, hadamard]
      labels: ["Original, Transformed, Hadamard", "Original, Transformed", Transformed, Hadamard]
    columns: {key: features, order: [spatial, gap, conv, cls]}   # labels: the header after Method
    cells:
      - {inputs: both_hadamard, features: spatial, shift: "0.79", angle: "0.52"}
      - {inputs: both_hadamard, features: gap, shift: "0.88", angle: "0.64"}
      - {inputs: both_hadamard, features: conv, shift: "0.77", angle: "0.48"}
      - {inputs: both_hadamard, features: cls, shift: "1.14", angle: "1.04"}
      - {inputs: both, features: spatial, shift: "0.79", angle: "0.56"}
      - {inputs: both, features: gap, shift: "0.92", angle: "0.68"}
      - {inputs: both, features: conv, shift: "0.77", angle: "0.52"}
      - {inputs: both, features: cls, shift: "1.12", angle: "1.32"}
      - {inputs: transformed, features: spatial, shift: "0.81", angle: "2.00"}
      - {inputs: transformed, features: gap, shift: "0.92", angle: "2.00"}
      - {inputs: transformed, features: conv, shift: "0.83", angle: "1.96"}
      - {inputs: transformed, features: cls, shift: "1.36", angle: "2.04"}
      - {inputs: hadamard, features: spatial, shift: "0.99", angle: "0.52"}
      - {inputs: hadamard, features: gap, shift: "1.05", angle: "0.81"}
      - {inputs: hadamard, features: conv, shift: "1.78", angle: "0.68"}
      - {inputs: hadamard, features: cls, shift: "1.54", angle: "1.16"}
