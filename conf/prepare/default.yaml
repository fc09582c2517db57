# Photo preparation of the real-photo path (ems_lightning.prepare.Preparation.from_config):
# portrait -> canonical eyebrow crop, fiber mask, (3, H, W) orientation map, pseudo camera, template head.
# Every stage is a registry entry {name, params}; swap a stage by naming another entry.

detector:                       # face_detectors: face box + two eye centres (photo pixels)
  name: haar
  params:
    face_cascade: haarcascade_frontalface_default.xml
    eye_cascades: [haarcascade_eye.xml, haarcascade_eye_tree_eyeglasses.xml]
    scale_factor: 1.1
    min_neighbors: 5
    eye_scale_factor: 1.05
    eye_min_neighbors: 3
    eye_size: [0.1, 0.5]        # smallest / largest eye box side / face width (smallest >= 8 px)
    min_face_frac: 0.08         # smallest face side / shorter image side
    max_side: 1024              # detect on a copy downscaled to this longer side
    equalize: false
    max_eye_v: 0.55             # eye centres above this fraction of the face height
    max_tilt_deg: 20.0
    separation: [0.28, 0.65]    # eye distance / face width
    max_size_ratio: 2.0
    merge_radius: 0.08          # average candidates within this fraction of the face width
    eye_fallback: true          # no plausible pair: eyes from the face box (eyes_from=face_box)
    fallback_eyes: [[0.30, 0.38], [0.70, 0.38]]

region:                         # brow_regions: eye similarity onto the dataset's frontal view
  name: eye_similarity
  params:
    crop_width: 384             # the model's input size
    crop_height: 160
    synth: {}                   # SynthConfig overrides of the canonical view (default dataset)
    center_styles: 64           # Monte-Carlo draws of the canonical eyebrow centre
    center_seed: 0
    antialias: true
    min_interocular_px: 8.0

mask:                           # brow_maskers: fiber mask of the crop (pixel sizes at 384 px width)
  name: darkness
  params:
    skin_close_px: 21.0         # closing disc of the local skin estimate
    skin_blur_px: 3.0
    threshold: otsu             # otsu | a relative darkness in (0, 1)
    min_threshold: 0.16
    fill_px: 9.0                # closing disc merging the fibers of a brow
    min_area_px: 80.0
    band_u: [0.03, 0.97]        # allowed box, fractions of the crop width / height
    band_v: [0.22, 0.80]
    eye_exclusion: [0.32, 0.14] # ellipse semi-axes around each eye / eye distance (null: off)
    drop_border_components: true
    max_lateral_tilt_deg: 45.0  # drop elongated components beside both eyes tilted more than this: temple hair (null: off)
    max_rise_iod: 0.45          # drop components centred more than this many eye distances above the eyes: forehead hair (null: off)
    min_area_fraction: 0.003    # below: "no eyebrow fibers visible in the brow region of X"

orientation:                    # orientation_filters: theta of the crop -> [m, cos2t*m, sin2t*m]
  name: gabor
  params:
    refine_passes: 3            # the paper's 3 passes of iterative refinement
