"""Point correspondences between two images: feature matching (:mod:`.features`) and the ground-truth filter
(:mod:`.gt_filter`). Imports ``geometry`` and nothing else of the project."""
