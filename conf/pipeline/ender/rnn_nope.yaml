# FiberEnder without the positional encoding (module=fiberender_nope) as the ending function.
#   ... pipeline/ender=rnn_nope ckpt.fiberender_nope=PATH
defaults:
  - rnn
  - _self_
params:
  checkpoint: ${oc.select:ckpt.fiberender_nope,null}
  module_type: fiberender_nope
