//! Joint names of the SMPL family, in the order the model files store the
//! joints. The files themselves carry no names; these are the names the
//! SMPL/SMPL-H/SMPL-X/MANO authors publish with their code.

const BODY: [&str; 22] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
];

/// Finger joints of one hand in file order (index, middle, pinky, ring, thumb).
const FINGERS: [&str; 15] = [
    "index1", "index2", "index3", "middle1", "middle2", "middle3", "pinky1", "pinky2", "pinky3",
    "ring1", "ring2", "ring3", "thumb1", "thumb2", "thumb3",
];

fn hand(side: &str) -> impl Iterator<Item = String> + '_ {
    FINGERS.iter().map(move |f| format!("{side}_{f}"))
}

/// SMPL: 24 joints.
pub fn smpl() -> Vec<String> {
    let mut v: Vec<String> = BODY.iter().map(|s| s.to_string()).collect();
    v.push("left_hand".into());
    v.push("right_hand".into());
    v
}

/// SMPL-H: 52 joints (22 body + 15 per hand).
pub fn smplh() -> Vec<String> {
    let mut v: Vec<String> = BODY.iter().map(|s| s.to_string()).collect();
    v.extend(hand("left"));
    v.extend(hand("right"));
    v
}

/// SMPL-X: 55 joints (22 body, jaw, two eyes, 15 per hand).
pub fn smplx() -> Vec<String> {
    let mut v: Vec<String> = BODY.iter().map(|s| s.to_string()).collect();
    v.push("jaw".into());
    v.push("left_eye_smplhf".into());
    v.push("right_eye_smplhf".into());
    v.extend(hand("left"));
    v.extend(hand("right"));
    v
}

/// MANO: 16 joints (wrist + 15 finger joints).
pub fn mano() -> Vec<String> {
    let mut v = vec!["wrist".to_string()];
    v.extend(FINGERS.iter().map(|s| s.to_string()));
    v
}

/// Generic names `joint_000`… for models without names of their own.
pub fn generic(k: usize) -> Vec<String> {
    (0..k).map(|i| format!("joint_{i:03}")).collect()
}
