# FiberEnder without the recurrent module (module=fiberender_norecurrent) as the ending function.
#   ... pipeline/ender=rnn_norecurrent ckpt.fiberender_norecurrent=PATH
defaults:
  - rnn
  - _self_
params:
  checkpoint: ${oc.select:ckpt.fiberender_norecurrent,null}
  module_type: fiberender_norecurrent
