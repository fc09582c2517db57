# The paper's FiberEnder as the ending function: one GRU step per growing step, stop where p(continue) < threshold.
#   ... pipeline/ender=rnn ckpt.fiberender=PATH   (a checkpoint of module=fiberender, _nope or _norecurrent)
name: rnn
params:
  checkpoint: ${oc.select:ckpt.fiberender,null}
  threshold: null    # null = the checkpoint's validation-calibrated threshold (val/threshold_best); e.g. 0.5
  max_steps: 64       # upper bound on the steps of any fiber
  device: ${oc.select:device,null}   # the task's `device` (null = CPU, where the checkpoint is loaded; e.g. cuda)
  module_type: null   # accept only this FiberEnder variant (null = any)
  step_length: ${oc.select:synthesis.step_length,0.014}   # warns if it differs from the step the ender was trained with
