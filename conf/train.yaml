# Entry config of train.py. Every group is a folder of conf/; pick one from the command line, e.g.
#   python train.py backbone=dino_vitb16 task=fmatrix data.n=32
defaults:
  - _self_
  - paths: default
  - data: imagenette
  - task: rigid            # task=fmatrix switches data to kitti unless data= is given too
  - backbone: dino_vitb16
  - scheduler: null        # cosine: the learning rate decays to 0 over the run (conf/scheduler/); null: constant (the paper names no schedule)
  - adaptation: null       # lora | freeze_0 ... freeze_12: finetune and backbone.freeze_blocks as one choice (conf/adaptation/, experiment=adapters_grid)
  - encoder: default
  - trainer: default
  - callbacks: default
  - logger: tensorboard
  - hydra: default
  - protocol: authors      # authors (the paper, and the authors' code where it is silent) | ours; docs/protocol.md
  - mini_task: null        # rigid | fmatrix: a task with the settings that let it train on stored maps on a CPU, over the groups above (conf/mini_task/, experiment=vit_vs_cnn_mini)
  - experiment: null
  - optional local: default   # conf/local/default.yaml (untracked): machine-specific paths

seed: 0                    # seeds init, training order and augmentation; data subsets use data.subset_seed
finetune: full             # full | head_conv (encoder convs + head) | head (head only, backbone frozen) | lora (adapters in the frozen backbone + encoder convs + head)
lora:                      # finetune=lora only (geo_transfer/models/lora.py, docs/backbones.md); peft's defaults
  rank: 8                  # r, the adapters' inner dimension
  alpha: 8                 # the update is scaled by alpha / rank
  dropout: 0.0             # dropout on the adapters' input while training
  target_modules: null     # name suffixes inside the blocks, e.g. [attn.qkv, attn.proj]; null: the backbone's default (ViT: attention q, k, v and output projections; CNN: the blocks' pointwise layers)
init_ckpt: null            # start from the weights of this checkpoint (no optimizer state): cross-domain transfer
resume: true               # resume an interrupted run from <run dir>/checkpoints/last.ckpt (its last validation)
force: false               # discard the run directory's metrics.json and checkpoints and train again
sweep_name: null           # -m sweeps: the sweep's directory name (null: from its command-line overrides)

optim:                     # the optimizer over two parameter groups, head + encoder convs and backbone (models/module.py)
  _target_: torch.optim.Adam   # paper: Adam; any torch.optim class, e.g. optim._target_=torch.optim.AdamW
  _partial_: true          # built by the module once the parameters exist
  lr: 1.0e-4               # paper: 1e-4 (its rigid search also tried 6e-5)
  backbone_lr: null        # the backbone group's lr (null = lr); read by the module, not passed to the class
  weight_decay: 0.0
  fused: null              # null: the fused kernel on a GPU, PyTorch's default elsewhere | true (also on the CPU: Adam, AdamW, SGD, Adagrad; docs/performance.md) | false (read by the module)

model:                     # how the network runs (not what it is: checkpoints do not depend on these)
  compile: false           # torch.compile the backbone; off: not yet measured on a GPU (benchmarks/throughput.py --compile), and each run pays the compile time again
  cache_maps: false        # a fixed backbone's maps of every pair computed once, then the encoder convs + head train on them: the same optimization, ~10x faster on a CPU; needs finetune=head_conv|head on items equal at every epoch (centre crops, no jitter), refused otherwise (geo_transfer/run/maps_cache.py); stored under paths.cache_dir/maps and read by every later run on the same backbone and pairs (any seed, head, loss)
  maps_dtype: float16      # how the stored maps are kept: float16 (half the memory; the same metrics, docs/performance.md) | float32 (bit-for-bit the maps of a run on the images)
  maps_engine: torch       # what runs the fixed backbone while its maps are computed: torch (the module) | onnxruntime (the module exported to ONNX in memory, ONNX Runtime's CPU kernels: Lite0 3x faster on a CPU, maps within 4e-5; docs/performance.md)

test:
  ckpt: best               # best | last: which checkpoint is tested
  baselines: true          # score the task's baselines on the same test pairs
  baseline_names: null     # null = zero (rigid) or constant + gt (fmatrix); add sift_ransac, sift_magsac, orb_ransac, eight_point to any list
  passes: 1                # test-time averaging over this many seeded random crops (the authors used 10; 1 = centre crop)

panel_pairs: 4             # val pairs drawn in TensorBoard (0 = none)
