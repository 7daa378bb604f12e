# scheduler=cosine: the learning rate decays to 0 over the run, stepped every optimizer step. T_max is the run's
# optimizer steps (Trainer.estimated_stepping_batches), given by the module when it builds the scheduler.
_target_: torch.optim.lr_scheduler.CosineAnnealingLR
_partial_: true
