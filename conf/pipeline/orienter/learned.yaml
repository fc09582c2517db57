# The paper's OriPredictor orientation field from a checkpoint of `train module=oripredictor`.
#   ... pipeline/orienter=learned ckpt.oripredictor=PATH
name: learned
params:
  checkpoint: ${oc.select:ckpt.oripredictor,null}
  device: ${oc.select:device,null}   # the task's `device` (null = CPU, where the checkpoint is loaded; e.g. cuda)
  chunk: 65536        # query points per decoder call
