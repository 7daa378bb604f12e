# Photometric jitter of training items (val/test never; data.eval_jitter=true for the authors' jittered evaluation;
# data.jitter_views=shared: one draw for both views of a rigid pair, the authors').
# Shared by every data set (in its defaults: `- _jitter@jitter`); `data.jitter=null` disables it.
# The paper names brightness, contrast and Gaussian blur without values; these are the authors' (Dataset.py
# get_transform: ColorJitter(brightness=0.3, contrast=0.3), GaussianBlur(kernel_size=3, sigma=(0.1, 0.35)) on
# every image; their code applies the same transform to val/test items too).
brightness: 0.3
contrast: 0.3
blur_prob: 1.0
blur_sigma: [0.1, 0.35]
blur_kernel: 3            # null: a kernel sized from sigma
