# Exercise profiles of the kinematic UKF.
#
# Values are the paper's, Goulao, "Kinematic Data Filtering with Unscented Kalman Filter",
# Appendix A.4: Table 1 (observation covariance), Table 2 (lower-body state covariance),
# Table 3 (upper-body state covariance), copied unchanged. All are PER-FRAME variances (30 Hz).
# Q and R are diagonal; P0 = 100 * Q.
#
# Q for any elapsed time dt (another frame rate, dropped frames, jittered stamps). The tables are
# the per-frame Q of the paper's discrete constant-velocity model: each frame (T = 1/30 s)
#   angle += T * velocity + w_a,  velocity += w_v,   w_a ~ (0, q_a), w_v ~ (0, q_v) independent
# (q_a the *_angle or root_position entry, q_v the matching velocity entry). s = dt / T such frames
# with no observation between them accumulate exactly
#   var(angle) = s q_a + T^2 q_v (s-1) s (2s-1) / 6,  cov(angle, velocity) = T q_v s (s-1) / 2,
#   var(velocity) = s q_v,  var(length) = s q_length,
# so Q(T) is the table, Q(2T) at 15 Hz and Q(6T) at 5 Hz are two and six per-frame steps, and
# for long gaps Q(dt) tends to the continuous white-noise-acceleration model of spectral density
# q_v / T (var(angle) -> (q_v / T) dt^3 / 3). Below one frame it is s times the table. No
# diagonal table is a continuous-time model's Q(T): those have cov(angle, velocity) = q T / 2,
# and matching var(angle) would need q_a >= q_v / 12 in per-frame units, which no table meets.
# Derivation and measurements: docs/decisions.md ("Process noise for any frame rate").
#
# Units. Positions, angles and lengths are m and rad. The paper steps its constant-velocity
# model once per frame, so its velocities are per frame (m/frame, rad/frame): velocity_units:
# per_frame (the default) reads the tables that way, and the filter, whose states are SI
# (m/s, rad/s), multiplies the velocity variances by 30^2 = 900; the filter is then the paper's
# filter in other units. velocity_units: per_second reads them as (m/s)^2 and (rad/s)^2 instead.
# Measured on simulated tests with known truth (docs/evaluation.md): read per second, the
# tables are far too tight for the motion of the tests (30SCS hip flexion RMSE 23 deg, the
# filter 2x worse than raw on position); read per frame, they follow it.
#
# Table 1 gives the observation covariance for the upper body only. This project uses the same
# value for the lower body (the paper states the observation covariance "was set equal for the
# positions of every joint").
#
# Keys not in the paper (this project's additions, documented in the README):
#   inferred_variance_scale  R multiplier for joints the SDK reports as inferred (state 1).
#   calibration_frames       the calibration window, in frames at 30 Hz: a time (paper: the first 30 frames
#                            = 1 s, while the person stands still), so 16 frames at 15 Hz and 6 at 5 Hz.
#   initial_posture          'standing' (2MS, US) or 'seated' (30SCS, 8FUAG), as in the paper.
#   reinit_after_s           a body unseen for longer than this re-initialises on its return.
#   gate_chi2                innovation gate: a joint whose 3-D innovation has a squared Mahalanobis
#                            distance above this (chi-square, 3 dof; 16.27 = p 0.999) against its
#                            predicted covariance is left out of that frame's update and counted.
#   gate_max_frames          a joint refused this long in a row (frames at 30 Hz: a time) passes again, and
#                            keeps passing until it fits the gate on its own: outliers and jumps last a few
#                            frames, a limb moving faster than the profile expects does not.
#   divergence_frames        that many consecutive frames (received, at any rate) with half or more of the joints gated (or a
#                            normalised innovation above 10x its degrees of freedom) re-initialise the
#                            chain from the current observation.
#   angle_prior_sd_rad       SD of a weak pseudo-observation pulling every angle towards 0 (the
#                            standing posture). Directions the joint positions cannot see (the neck's
#                            spin about the neck-head line, the split of a twist between spine_base and
#                            spine_mid, hip rotation with a straight knee) otherwise random-walk without
#                            bound under the constant-velocity model and drag the chain off (measured:
#                            upper chain drifting to 6-43 mm error on a static noise-free posture within
#                            20 s). 1 rad is far weaker than the joint observations of any observable angle.
#                            The root's heading has no prior (a person may face any way), nor has a knee in
#                            a frame that uses its hip, knee and ankle: they fix a hinge's angle, and the prior
#                            only pulled the bent knee towards straight (docs/evaluation.md).
#   pelvis_tilt_prior_sd_rad the same prior, tighter, on pelvis flexion and abduction: the hips lie almost
#                            on the pelvis's flexion axis, so the lower chain's joints barely see its tilt,
#                            and hip flexion absorbed it (simulated chair stand: pelvis -47 deg for a true
#                            -7, hip flexion 36 deg for a true 81, the leg positions right all along).
#   pelvis_tilt_trunk_share  (optional, 0 to 1, default 0) that prior's mean on pelvis flexion is this share of
#                            the frame's trunk lean (spine_base -> spine_mid from the vertical) instead of
#                            upright: the pelvis tilts forward with the trunk, which the legs' joints cannot
#                            show. 0.5: UI-PRMD hip flexion nearer Vicon's Plug-in Gait (deep squat RMSE
#                            13.8 -> 11.0 deg, sit to stand 14.1 -> 9.0; docs/evaluation.md).
#   gate_length_m            (optional, default 0.10) a joint whose observed links differ from their calibrated
#                            lengths by more than this (m) is an outlier whatever the covariance says: its
#                            observation variance becomes at least its length error squared for that frame
#                            (along the link only for a joint that slid along it alone: core/screening.py)
#                            (Kinect v2 leg links breathe by 20-29 mm SD, 90th percentile about 40 mm).
#                            8FUAG uses 0.15: calibrated seated, its standing and walking legs read 2-3 cm
#                            longer, and 0.10 down-weighted good joints (clean RMSE 20.1 vs 19.8 mm, hip
#                            flexion 5.0 vs 4.9 deg; under faults 23.9 vs 23.0 mm, seeds 1-6).
#   joint_variance_scale     per kind of joint (hip, knee, ankle, foot, elbow, wrist, ...; the joint name
#                            without its side), a multiplier of observation_variance_m2; kinds not named
#                            keep 1. The paper's R is one value for every joint; the Kinect's ankles and feet
#                            are its noisiest joints (Otte et al. 2016) and the shank, whose far end they are,
#                            breathes by 27-29 mm SD (KIMORE, facts.md), so with R = 1e-4 (1 cm SD) they pull
#                            the constant-length leg off and the knee with it. 10 gives them about 3 cm SD.
#                            Measured (docs/evaluation.md): 2MS knee-peak height error SD 1.2 -> 0.6 cm and leg
#                            RMSE 21.6 -> 19.7 mm; 30SCS and US better too. 8FUAG has no scale: its R is already
#                            1e-3 (3 cm SD for every joint), and 10 on top made it worse (legs 19.6 -> 23.2 mm).
#   twist_prior_sd_rad       the same, for the spins the joints barely see (spine_mid, spine_shoulder and neck
#                            rotation, the clavicles' spin and protraction): they trade with the root's heading
#                            and with each other, and wandered to +-360 deg in simulated chair stands.
#
# A site can add a profile here (a new top-level key under `profiles`) without code changes.
profiles:
  2MS:
    description: 2-minute step test (Senior Fitness Test)
    initial_posture: standing
    observation_variance_m2: 1.0e-4
    inferred_variance_scale: 10.0
    calibration_frames: 30
    reinit_after_s: 0.5
    angle_prior_sd_rad: 1.0
    pelvis_tilt_prior_sd_rad: 0.15
    pelvis_tilt_trunk_share: 0.5
    twist_prior_sd_rad: 0.35
    joint_variance_scale: {ankle: 10.0, foot: 10.0}
    gate_chi2: 16.27
    gate_max_frames: 5
    divergence_frames: 10
    lower:
      root_position: 1.0e-6
      root_velocity: 1.0e-4
      root_angle: 1.0e-6
      root_angular_velocity: 1.0e-4
      hip_angle: 1.0e-6
      hip_angular_velocity: 1.0e-1
      knee_angle: 1.0e-6
      knee_angular_velocity: 1.0e-1
      ankle_angle: 1.0e-6
      ankle_angular_velocity: 1.0e-4
      link_length: 1.0e-9
    upper:
      root_position: 1.0e-8
      root_velocity: 1.0e-6
      root_angle: 1.0e-8
      root_angular_velocity: 1.0e-6
      spine_angle: 1.0e-8
      spine_angular_velocity: 1.0e-6
      neck_angle: 1.0e-8
      neck_angular_velocity: 1.0e-6
      shoulder_center_angle: 1.0e-8
      shoulder_center_angular_velocity: 1.0e-6
      shoulder_angle: 1.0e-8
      shoulder_angular_velocity: 1.0e-5
      elbow_angle: 1.0e-8
      elbow_angular_velocity: 1.0e-5
      link_length: 1.0e-11
  30SCS:
    description: 30-second chair stand test (Senior Fitness Test)
    initial_posture: seated
    observation_variance_m2: 1.0e-4
    inferred_variance_scale: 10.0
    calibration_frames: 30
    reinit_after_s: 0.5
    angle_prior_sd_rad: 1.0
    pelvis_tilt_prior_sd_rad: 0.15
    pelvis_tilt_trunk_share: 0.5
    twist_prior_sd_rad: 0.35
    joint_variance_scale: {ankle: 10.0, foot: 10.0}
    gate_chi2: 16.27
    gate_max_frames: 5
    divergence_frames: 10
    lower:
      root_position: 1.0e-6
      root_velocity: 1.0e-3
      root_angle: 1.0e-6
      root_angular_velocity: 1.0e-3
      hip_angle: 1.0e-6
      hip_angular_velocity: 1.0e-3
      knee_angle: 1.0e-6
      knee_angular_velocity: 1.0e-2
      ankle_angle: 1.0e-6
      ankle_angular_velocity: 1.0e-4
      link_length: 1.0e-9
    upper:
      root_position: 1.0e-7
      root_velocity: 1.0e-4
      root_angle: 1.0e-7
      root_angular_velocity: 1.0e-5
      spine_angle: 1.0e-7
      spine_angular_velocity: 1.0e-5
      neck_angle: 1.0e-7
      neck_angular_velocity: 1.0e-5
      shoulder_center_angle: 1.0e-7
      shoulder_center_angular_velocity: 1.0e-5
      shoulder_angle: 1.0e-7
      shoulder_angular_velocity: 1.0e-5
      elbow_angle: 1.0e-7
      elbow_angular_velocity: 1.0e-4
      link_length: 1.0e-10
  8FUAG:
    description: 8-foot up-and-go test (Senior Fitness Test)
    initial_posture: seated
    observation_variance_m2: 1.0e-3
    inferred_variance_scale: 10.0
    calibration_frames: 30
    reinit_after_s: 0.5
    angle_prior_sd_rad: 1.0
    pelvis_tilt_prior_sd_rad: 0.15
    pelvis_tilt_trunk_share: 0.5
    twist_prior_sd_rad: 0.35
    gate_length_m: 0.15  # seated calibration: standing, the legs' links read 2-3 cm longer (see header)
    gate_chi2: 16.27
    gate_max_frames: 5
    divergence_frames: 10
    lower:
      root_position: 1.0e-6
      root_velocity: 1.0e-2
      root_angle: 1.0e-6
      root_angular_velocity: 1.0e-2
      hip_angle: 1.0e-6
      hip_angular_velocity: 1.0e-3
      knee_angle: 1.0e-6
      knee_angular_velocity: 1.0e-1
      ankle_angle: 1.0e-6
      ankle_angular_velocity: 1.0e-1
      link_length: 1.0e-9
    upper:
      root_position: 1.0e-7
      root_velocity: 1.0e-3
      root_angle: 1.0e-7
      root_angular_velocity: 1.0e-3
      spine_angle: 1.0e-7
      spine_angular_velocity: 1.0e-4
      neck_angle: 1.0e-7
      neck_angular_velocity: 1.0e-4
      shoulder_center_angle: 1.0e-7
      shoulder_center_angular_velocity: 1.0e-4
      shoulder_angle: 1.0e-7
      shoulder_angular_velocity: 1.0e-4
      elbow_angle: 1.0e-7
      elbow_angular_velocity: 1.0e-4
      link_length: 1.0e-10
  US:
    description: unipedal stance (static balance; not part of the Senior Fitness Test)
    initial_posture: standing
    observation_variance_m2: 1.0e-4
    inferred_variance_scale: 10.0
    calibration_frames: 30
    reinit_after_s: 0.5
    angle_prior_sd_rad: 1.0
    pelvis_tilt_prior_sd_rad: 0.15
    pelvis_tilt_trunk_share: 0.5
    twist_prior_sd_rad: 0.35
    joint_variance_scale: {ankle: 10.0, foot: 10.0}
    gate_chi2: 16.27
    gate_max_frames: 5
    divergence_frames: 10
    lower:
      root_position: 1.0e-8
      root_velocity: 1.0e-6
      root_angle: 1.0e-8
      root_angular_velocity: 1.0e-6
      hip_angle: 1.0e-8
      hip_angular_velocity: 1.0e-6
      knee_angle: 1.0e-8
      knee_angular_velocity: 1.0e-5
      ankle_angle: 1.0e-8
      ankle_angular_velocity: 1.0e-5
      link_length: 1.0e-11
    upper:
      root_position: 1.0e-8
      root_velocity: 1.0e-6
      root_angle: 1.0e-8
      root_angular_velocity: 1.0e-6
      spine_angle: 1.0e-8
      spine_angular_velocity: 1.0e-6
      neck_angle: 1.0e-8
      neck_angular_velocity: 1.0e-6
      shoulder_center_angle: 1.0e-8
      shoulder_center_angular_velocity: 1.0e-6
      shoulder_angle: 1.0e-8
      shoulder_angular_velocity: 1.0e-5
      elbow_angle: 1.0e-8
      elbow_angular_velocity: 1.0e-4
      link_length: 1.0e-11
