# Anatomical ranges of motion of every degree of freedom, in degrees, [min, max] in this project's
# sign conventions (kinect_ukf_ros/core/chains.py: flexion positive; abduction positive outward;
# rotation positive internal; midline joints: right lateral bending and turning left positive).
# `null` leaves that side unbounded.
#
# Sources: US VA rating schedule, 38 CFR 4.71 plates I-II (hip flexion 0-125, extension 0-30,
# abduction 0-45, adduction 0-25, external rotation 0-60, internal rotation 0-40; knee flexion
# 0-140; ankle dorsiflexion 0-20, plantarflexion 0-45; shoulder flexion and abduction 0-180,
# rotation 0-90 each way; elbow flexion 0-145), widened by a tolerance of 10 degrees each side
# (Kinect joint centres are not bone axes; people differ). Knee and elbow allow 10 degrees of
# hyperextension. The ankle's zero is the foot link perpendicular to the shank; the Kinect "foot"
# joint sits forward and down of the ankle, so a person standing reads about -30 degrees there:
# its range is widened to keep that. Trunk, neck and shoulder-girdle ranges are generous bounds that
# only catch non-anatomical estimates (a knee bent backwards, a head turned 180 degrees).
#
# The filter clips the posterior mean into these ranges after every step (and zeroes an angular
# velocity that points further out), so no output frame leaves them.
limits_deg:
  pelvis_flexion: [-90, 90]
  pelvis_abduction: [-90, 90]
  pelvis_rotation: [null, null]
  hip_right_flexion: [-40, 135]
  hip_left_flexion: [-40, 135]
  hip_right_abduction: [-35, 55]
  hip_left_abduction: [-35, 55]
  hip_right_rotation: [-70, 50]
  hip_left_rotation: [-70, 50]
  knee_right_flexion: [-10, 150]
  knee_left_flexion: [-10, 150]
  ankle_right_flexion: [-80, 40]
  ankle_left_flexion: [-80, 40]
  ankle_right_rotation: [-45, 45]
  ankle_left_rotation: [-45, 45]
  spine_base_flexion: [-90, 90]
  spine_base_abduction: [-90, 90]
  spine_base_rotation: [null, null]
  spine_mid_flexion: [-40, 100]
  spine_mid_abduction: [-55, 55]
  spine_mid_rotation: [-55, 55]
  sternoclavicular_left_flexion: [-45, 45]
  sternoclavicular_right_flexion: [-45, 45]
  sternoclavicular_left_abduction: [-45, 55]
  sternoclavicular_right_abduction: [-45, 55]
  sternoclavicular_left_rotation: [-45, 45]
  sternoclavicular_right_rotation: [-45, 45]
  shoulder_left_flexion: [-70, 190]
  shoulder_right_flexion: [-70, 190]
  shoulder_left_abduction: [-40, 190]
  shoulder_right_abduction: [-40, 190]
  shoulder_left_rotation: [-100, 100]
  shoulder_right_rotation: [-100, 100]
  elbow_left_flexion: [-10, 155]
  elbow_right_flexion: [-10, 155]
  spine_shoulder_flexion: [-70, 80]
  spine_shoulder_abduction: [-55, 55]
  spine_shoulder_rotation: [-90, 90]
  neck_flexion: [-70, 80]
  neck_abduction: [-55, 55]
  neck_rotation: [-90, 90]
