# Aggregate paper-table runs (evaluate -m experiment=table_*) into markdown, beside the paper's numbers.
#   python -m ems_lightning tables dir=outputs/tables/default [out=results.md [overwrite=true]] [header=FILE]
defaults:
  - _self_
  - hydra: quiet

task_name: tables
dir: ???          # a folder (or a list [a,b]) searched recursively for metrics.json of table rows
out: null         # write the markdown here (atomically); null = print it only
overwrite: false  # true: replace an existing `out` (false: an existing `out` is an error)
header: null      # a markdown file put first (e.g. the reproduction's command, commit and timings)
footer: null      # a markdown file put last (e.g. hand-written notes on the orderings that fail)
digits: 4         # significant digits of the measured values

# The paper's tables: the columns (metric keys of metrics.json), the rows in print order with their
# labels and the paper's values, and the orderings the paper's numbers show (checked and printed).
# better: lower | higher; an ordering lists rows from best to worst.
tables:
  roots:
    title: Localization of fiber roots (DCD / NDE at φ = 0.04, 0.02, 0.01; lower is better)
    columns: [dcd@0.04, nde@0.04, dcd@0.02, nde@0.02, dcd@0.01, nde@0.01, num_roots]
    better: {dcd@0.04: lower, nde@0.04: lower, dcd@0.02: lower, nde@0.02: lower, dcd@0.01: lower, nde@0.01: lower}
    rows:
      random: {label: Random, paper: {dcd@0.04: 0.2147, nde@0.04: 21.57, dcd@0.02: 0.0811, nde@0.02: 7.503, dcd@0.01: 0.03267, nde@0.01: 2.506}}
      rootfinder: {label: RootFinder, paper: {dcd@0.04: 0.1261, nde@0.04: 15.13, dcd@0.02: 0.04811, nde@0.02: 5.078, dcd@0.01: 0.02222, nde@0.01: 1.735}}
      rootfinder_count: {label: "RootFinder, integral count (ours)", paper: {}}
    orderings:
      - {rows: [rootfinder, random], metrics: [dcd@0.04, nde@0.04, dcd@0.02, nde@0.02, dcd@0.01, nde@0.01]}
      - {rows: [rootfinder_count, random], metrics: [dcd@0.04, nde@0.04, dcd@0.02, nde@0.02, dcd@0.01, nde@0.01], note: "the registered alternative in the paper's place"}
  length:
    title: Determination of fiber length (MLE ×10⁻², lower is better; ground-truth roots, OriPredictor field)
    columns: [mle, iou, fdo]
    better: {mle: lower, iou: higher, fdo: lower}
    rows:
      mean_length: {label: End with mean length (Baseline), paper: {mle: 2.9926}}
      mesh_cut: {label: Cut by ground-truth mesh, paper: {mle: 4.0739}}
      norecurrent: {label: FiberEnder w/o recurrent module, paper: {mle: 4.2130}}
      nope: {label: FiberEnder w/o PE, paper: {mle: 1.8070}}
      full: {label: FiberEnder, paper: {mle: 1.6229}}
    orderings:
      - {rows: [full, nope, mean_length, mesh_cut, norecurrent], metrics: [mle]}
  comparison:
    title: "Comparison with related methods (IoU higher, FDO lower is better; the paper's Herrera et al. 2010 row: 0.5095 / 0.9752)"
    columns: [iou, fdo, num_fibers, seconds_per_view]
    better: {iou: higher, fdo: lower}
    rows:
      rule_based: {label: "Rule-based (paper: Rotger et al. 2019)", paper: {iou: 0.5126, fdo: 0.9848}}
      scalp_svr: {label: Scalp hair SVR, paper: {iou: 0.6160, fdo: 0.2758}}
      ems: {label: "EMS (RootFinder integral count)", paper: {iou: 0.8756, fdo: 0.2480}}
      ems_dbscan: {label: "EMS (paper's DBSCAN count)", paper: {iou: 0.8756, fdo: 0.2480}}
    orderings:
      - {rows: [ems, scalp_svr, rule_based], metrics: [iou, fdo]}
      - {rows: [ems_dbscan, scalp_svr, rule_based], metrics: [iou, fdo], note: "the paper's DBSCAN count"}
  ablation:
    title: Ablation study (IoU higher, FDO lower is better)
    columns: [iou, fdo, num_fibers, seconds_per_view]
    better: {iou: higher, fdo: lower}
    rows:
      baseline: {label: Baseline (random roots + mean length), paper: {iou: 0.5665, fdo: 0.2425}}
      rootfinder: {label: "Baseline + RootFinder (integral count)", paper: {iou: 0.8440, fdo: 0.2655}}
      fiberender: {label: Baseline + FiberEnder, paper: {iou: 0.5918, fdo: 0.2338}}
      full: {label: "Full (RootFinder integral count)", paper: {iou: 0.8756, fdo: 0.2480}}
      rootfinder_dbscan: {label: "Baseline + RootFinder (paper's DBSCAN count)", paper: {iou: 0.8440, fdo: 0.2655}}
      full_dbscan: {label: "Full (paper's DBSCAN count)", paper: {iou: 0.8756, fdo: 0.2480}}
    orderings:
      - {rows: [full, rootfinder, fiberender, baseline], metrics: [iou]}
      - {rows: [fiberender, baseline, full, rootfinder], metrics: [fdo], note: "the paper's FDO order"}
      - {rows: [full_dbscan, rootfinder_dbscan, fiberender, baseline], metrics: [iou], note: "the paper's DBSCAN count"}
