//! Humanoid bone roles of a skeleton's joints, found from joint names and the hierarchy: the shared vocabulary of
//! the standing rest pose ([`crate::pose`]) and of retargeting ([`crate::retarget`]).
//!
//! [`HumanBone`] follows the VRM / Unity humanoid names (`hips`, `spine`, `chest`, `upperChest`, `neck`, `head`,
//! `leftShoulder`, `leftUpperArm`, `leftLowerArm`, `leftHand`, `leftUpperLeg`, `leftLowerLeg`, `leftFoot`, `leftToes`
//! and the right side). [`classify`] recognises, without configuration, the conventions of Mixamo (`mixamorig:`
//! prefix, `LeftArm`, `LeftUpLeg`, `LeftToeBase`), Bandai (`UpperArm_L`), the Unreal Mannequin (`pelvis`,
//! `spine_01`, `clavicle_l`, `thigh_l`, `calf_l`, `ball_l`), Unity / VRM humanoid, CMU (`LowerBack`, `LHipJoint`)
//! and Blender suffixes (`UpperArm.L`), and generic chains such as glTF sample rigs' `leg_joint_L_1..5`:
//! 1. a name is cut to its last `:` / `|` segment, split into lower-case words (separators, camelCase and digits),
//!    its side read from a `l` / `left` / `r` / `right` word or prefix, and its part from keywords (fingers, IK,
//!    twist and helper joints are never mapped);
//! 2. parts that do not say where along their chain they are (`arm`, `leg`, torso words like `spine_02`) take the
//!    roles left free in their side's chain, in hierarchy order (e.g. Mixamo `LeftArm` between `LeftShoulder` and
//!    `LeftForeArm` becomes `leftUpperArm`; four unnamed leg joints become upper leg, lower leg, foot, toes);
//! 3. without a joint named hips / pelvis, the torso joint (or root) that carries the legs is the hips.
//!
//! A role is given to at most one joint (the first in hierarchy order). Everything here is plain data; nothing
//! reads files.

use glam::Vec3;

/// A humanoid bone role (VRM / Unity humanoid vocabulary).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum HumanBone {
    Hips,
    Spine,
    Chest,
    UpperChest,
    Neck,
    Head,
    LeftShoulder,
    LeftUpperArm,
    LeftLowerArm,
    LeftHand,
    RightShoulder,
    RightUpperArm,
    RightLowerArm,
    RightHand,
    LeftUpperLeg,
    LeftLowerLeg,
    LeftFoot,
    LeftToes,
    RightUpperLeg,
    RightLowerLeg,
    RightFoot,
    RightToes,
}

impl HumanBone {
    /// Every role, in the order above.
    pub const ALL: [HumanBone; 22] = [
        HumanBone::Hips,
        HumanBone::Spine,
        HumanBone::Chest,
        HumanBone::UpperChest,
        HumanBone::Neck,
        HumanBone::Head,
        HumanBone::LeftShoulder,
        HumanBone::LeftUpperArm,
        HumanBone::LeftLowerArm,
        HumanBone::LeftHand,
        HumanBone::RightShoulder,
        HumanBone::RightUpperArm,
        HumanBone::RightLowerArm,
        HumanBone::RightHand,
        HumanBone::LeftUpperLeg,
        HumanBone::LeftLowerLeg,
        HumanBone::LeftFoot,
        HumanBone::LeftToes,
        HumanBone::RightUpperLeg,
        HumanBone::RightLowerLeg,
        HumanBone::RightFoot,
        HumanBone::RightToes,
    ];

    /// The VRM humanoid name (`"leftUpperArm"`), as used in retarget maps and reports.
    pub fn name(self) -> &'static str {
        use HumanBone::*;
        match self {
            Hips => "hips",
            Spine => "spine",
            Chest => "chest",
            UpperChest => "upperChest",
            Neck => "neck",
            Head => "head",
            LeftShoulder => "leftShoulder",
            LeftUpperArm => "leftUpperArm",
            LeftLowerArm => "leftLowerArm",
            LeftHand => "leftHand",
            RightShoulder => "rightShoulder",
            RightUpperArm => "rightUpperArm",
            RightLowerArm => "rightLowerArm",
            RightHand => "rightHand",
            LeftUpperLeg => "leftUpperLeg",
            LeftLowerLeg => "leftLowerLeg",
            LeftFoot => "leftFoot",
            LeftToes => "leftToes",
            RightUpperLeg => "rightUpperLeg",
            RightLowerLeg => "rightLowerLeg",
            RightFoot => "rightFoot",
            RightToes => "rightToes",
        }
    }

    /// The role called `name` ([`HumanBone::name`], case-insensitive).
    pub fn from_name(name: &str) -> Option<HumanBone> {
        HumanBone::ALL.into_iter().find(|b| b.name().eq_ignore_ascii_case(name))
    }

    /// Direction of the bone that ends at a joint of this role, in the standing T-pose of a character facing +Z
    /// with +Y up (its left hand towards +X): torso, neck and head up, arms out to their side, legs down, toes
    /// forward. For the hips (no incoming bone) it is +Y.
    pub fn t_pose_direction(self) -> Vec3 {
        use HumanBone::*;
        match self {
            Hips | Spine | Chest | UpperChest | Neck | Head => Vec3::Y,
            LeftShoulder | LeftUpperArm | LeftLowerArm | LeftHand => Vec3::X,
            RightShoulder | RightUpperArm | RightLowerArm | RightHand => Vec3::NEG_X,
            LeftUpperLeg | RightUpperLeg => Vec3::NEG_Y,
            LeftLowerLeg | LeftFoot | RightLowerLeg | RightFoot => Vec3::NEG_Y,
            LeftToes | RightToes => Vec3::Z,
        }
    }

    /// True for the feet and toes (the joints that touch the ground).
    pub fn is_foot(self) -> bool {
        matches!(self, HumanBone::LeftFoot | HumanBone::RightFoot | HumanBone::LeftToes | HumanBone::RightToes)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

/// What a name says about a joint, before the chain rules.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    Hips,
    /// Any torso word (spine, chest, torso, abdomen, back, waist).
    Torso,
    Neck,
    Head,
    Shoulder,
    UpperArm,
    LowerArm,
    Hand,
    /// `arm` without upper / lower.
    Arm,
    UpperLeg,
    LowerLeg,
    Foot,
    Toes,
    /// `leg` without upper / lower.
    Leg,
}

/// Lower-case words of a joint name: the last `:`/`|` segment split at separators, camelCase humps and digit runs.
fn words(name: &str) -> Vec<String> {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let chars: Vec<char> = base.chars().collect();
    let mut out = Vec::new();
    let mut cur = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if let Some(&p) = cur.chars().last().as_ref() {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            let hump = (p.is_lowercase() && c.is_uppercase()) || (p.is_uppercase() && c.is_uppercase() && next_lower);
            let digit_edge = p.is_ascii_digit() != c.is_ascii_digit();
            if hump || digit_edge {
                out.push(std::mem::take(&mut cur));
            }
        }
        cur.push(c);
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out.into_iter().map(|w| w.to_lowercase()).collect()
}

/// Side and part of one joint name.
fn read_name(name: &str) -> (Option<Side>, Option<Part>) {
    let ws = words(name);
    let mut side = None;
    let mut core = String::new();
    for w in &ws {
        match w.as_str() {
            "l" | "left" => side = Some(Side::Left),
            "r" | "right" => side = Some(Side::Right),
            w if w.chars().all(|c| c.is_ascii_digit()) => {}
            "joint" | "jnt" | "skeleton" | "bone" | "def" | "mixamorig" | "bip" | "bind" | "j" | "b" | "c" => {}
            w => {
                let w = if let Some(rest) = w.strip_prefix("left").filter(|r| !r.is_empty()) {
                    side = Some(Side::Left);
                    rest
                } else if let Some(rest) = w.strip_prefix("right").filter(|r| !r.is_empty()) {
                    side = Some(Side::Right);
                    rest
                } else {
                    w
                };
                core.push_str(w);
            }
        }
    }
    let has = |k: &str| core.contains(k);
    const NEVER: [&str; 16] =
        ["thumb", "index", "middle", "ring", "pinky", "little", "finger", "ik", "pole", "target", "twist", "helper", "end", "nub", "roll", "eye"];
    if NEVER.iter().any(|k| has(k)) || core.is_empty() {
        return (side, None);
    }
    let part = if has("toe") || has("ball") {
        Some(Part::Toes)
    } else if has("foot") || has("ankle") {
        Some(Part::Foot)
    } else if has("forearm") || has("lowerarm") || has("elbow") {
        Some(Part::LowerArm)
    } else if has("upperarm") || has("humerus") {
        Some(Part::UpperArm)
    } else if has("shoulder") || has("clavicle") || has("collar") {
        Some(Part::Shoulder)
    } else if has("hand") || has("wrist") || has("palm") {
        Some(Part::Hand)
    } else if has("upleg") || has("upperleg") || has("thigh") {
        Some(Part::UpperLeg)
    } else if has("lowerleg") || has("calf") || has("shin") || has("knee") {
        Some(Part::LowerLeg)
    } else if has("arm") {
        Some(Part::Arm)
    } else if has("leg") {
        Some(Part::Leg)
    } else if has("pelvis") || core == "hips" || core == "hip" || core == "hipjoint" {
        // with a side ("LeftHip", CMU's "LHipJoint") it is the top of a leg chain, not the hips
        if side.is_some() { Some(Part::Leg) } else { Some(Part::Hips) }
    } else if has("neck") {
        Some(Part::Neck)
    } else if has("head") {
        Some(Part::Head)
    } else if has("spine") || has("chest") || has("torso") || has("abdomen") || has("back") || has("waist") {
        Some(Part::Torso)
    } else {
        None
    };
    (side, part)
}

/// Humanoid role of every joint of a hierarchy (`names` and `parents` of equal length, parents before children,
/// `parents[root] < 0`); `None` for joints that are not mapped (fingers, helpers, dummies, unknown names). See the
/// module doc for the rules.
pub fn classify(names: &[String], parents: &[i32]) -> Vec<Option<HumanBone>> {
    use HumanBone::*;
    let n = names.len().min(parents.len());
    let read: Vec<(Option<Side>, Option<Part>)> = names[..n].iter().map(|s| read_name(s)).collect();
    let mut roles: Vec<Option<HumanBone>> = vec![None; n];
    let depth = |mut j: usize| {
        let mut d = 0;
        while parents[j] >= 0 && (parents[j] as usize) < n && d <= n {
            j = parents[j] as usize;
            d += 1;
        }
        d
    };
    // hierarchy order: by depth, then index
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&j| (depth(j), j));
    let is_ancestor = |a: usize, mut j: usize| {
        let mut guard = 0;
        while parents[j] >= 0 && guard <= n {
            j = parents[j] as usize;
            if j == a {
                return true;
            }
            guard += 1;
        }
        false
    };
    // limb chains: explicit roles stay, generic ones fill the free roles in order
    let chains: [(Side, [Part; 4], [HumanBone; 4]); 4] = [
        (Side::Left, [Part::Shoulder, Part::UpperArm, Part::LowerArm, Part::Hand], [LeftShoulder, LeftUpperArm, LeftLowerArm, LeftHand]),
        (Side::Right, [Part::Shoulder, Part::UpperArm, Part::LowerArm, Part::Hand], [RightShoulder, RightUpperArm, RightLowerArm, RightHand]),
        (Side::Left, [Part::UpperLeg, Part::LowerLeg, Part::Foot, Part::Toes], [LeftUpperLeg, LeftLowerLeg, LeftFoot, LeftToes]),
        (Side::Right, [Part::UpperLeg, Part::LowerLeg, Part::Foot, Part::Toes], [RightUpperLeg, RightLowerLeg, RightFoot, RightToes]),
    ];
    for (ci, (side, parts, bones)) in chains.iter().enumerate() {
        let generic = if ci < 2 { Part::Arm } else { Part::Leg };
        let members: Vec<usize> =
            order.iter().copied().filter(|&j| read[j].0 == Some(*side) && read[j].1.is_some_and(|p| parts.contains(&p) || p == generic)).collect();
        let explicit: Vec<Option<usize>> = members.iter().map(|&j| parts.iter().position(|p| Some(*p) == read[j].1)).collect();
        if explicit.iter().all(|e| e.is_none()) {
            // only generic names: the chain from its first joint (arms: shoulder only when there are four)
            let start = if ci < 2 && members.len() < 4 { 1 } else { 0 };
            for (k, &j) in members.iter().enumerate() {
                if let Some(b) = bones.get(start + k) {
                    roles[j] = Some(*b);
                }
            }
            continue;
        }
        // explicit roles anchor the chain, first come first served; a repeated one counts as generic (CMU's
        // LeftShoulder below LeftCollar is the upper arm). Anchors need not be in chain order: an IK foot may hang
        // from the root, above its leg.
        let mut slot: Vec<Option<usize>> = vec![None; members.len()];
        let mut taken = [false; 4];
        for k in 0..members.len() {
            if let Some(s) = explicit[k]
                && !taken[s]
            {
                slot[k] = Some(s);
                taken[s] = true;
            }
        }
        // generic runs take the free slots between their anchors: nearest the next anchor first (CMU's
        // LHipJoint, LeftHip above LeftKnee: LeftHip is the upper leg), after the last anchor in order
        let mut k = 0;
        while k < members.len() {
            if slot[k].is_some() {
                k += 1;
                continue;
            }
            let run_end = (k..members.len()).find(|&i| slot[i].is_some()).unwrap_or(members.len());
            let lo = if k == 0 { 0 } else { slot[k - 1].map_or(0, |s| s + 1) };
            match slot.get(run_end).copied().flatten() {
                Some(hi) => {
                    let mut free = (lo..hi).rev().filter(|&s| !taken[s]);
                    for i in (k..run_end).rev() {
                        slot[i] = free.next();
                    }
                }
                None => {
                    let mut free = (lo..4).filter(|&s| !taken[s]);
                    for s in &mut slot[k..run_end] {
                        *s = free.next();
                    }
                }
            }
            for s in slot[k..run_end].iter().flatten() {
                taken[*s] = true;
            }
            k = run_end;
        }
        for (k, &j) in members.iter().enumerate() {
            if let Some(s) = slot[k] {
                roles[j] = Some(bones[s]);
            }
        }
    }
    let first_with = |part: Part, roles: &Vec<Option<HumanBone>>| {
        order.iter().copied().find(|&j| read[j].1 == Some(part) && read[j].0.is_none() && roles[j].is_none())
    };
    // hips: a joint named so, else the torso joint / root that carries the upper legs
    let legs: Vec<usize> = (0..n).filter(|&j| matches!(roles[j], Some(LeftUpperLeg | RightUpperLeg))).collect();
    let hips = first_with(Part::Hips, &roles).or_else(|| {
        order
            .iter()
            .copied()
            .filter(|&j| roles[j].is_none() && !legs.is_empty() && legs.iter().all(|&l| is_ancestor(j, l)))
            .rfind(|&j| matches!(read[j].1, Some(Part::Torso) | None))
    });
    if let Some(h) = hips {
        roles[h] = Some(Hips);
    }
    // torso chain: torso words above the hips, in order; 1 -> spine, 2 -> spine chest, 3+ -> spine chest .. upperChest
    let torso: Vec<usize> =
        order.iter().copied().filter(|&j| roles[j].is_none() && read[j].1 == Some(Part::Torso) && hips.is_none_or(|h| is_ancestor(h, j))).collect();
    match torso.len() {
        0 => {}
        1 => roles[torso[0]] = Some(Spine),
        2 => {
            roles[torso[0]] = Some(Spine);
            roles[torso[1]] = Some(Chest);
        }
        k => {
            roles[torso[0]] = Some(Spine);
            roles[torso[1]] = Some(Chest);
            roles[torso[k - 1]] = Some(UpperChest);
        }
    }
    let necks: Vec<usize> = order.iter().copied().filter(|&j| roles[j].is_none() && read[j].1 == Some(Part::Neck)).collect();
    let head = first_with(Part::Head, &roles);
    if let Some(&nk) = necks.first() {
        roles[nk] = Some(Neck);
    }
    match head {
        Some(h) => roles[h] = Some(Head),
        // "neck_joint_1, neck_joint_2" without a head: the last neck joint is the head
        None if necks.len() >= 2 => roles[necks[necks.len() - 1]] = Some(Head),
        None => {}
    }
    // one joint per role: the first in hierarchy order keeps it
    let mut seen = std::collections::HashSet::new();
    for &j in &order {
        if let Some(r) = roles[j]
            && !seen.insert(r)
        {
            roles[j] = None;
        }
    }
    roles
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roles_of(names: &[&str], parents: &[i32]) -> Vec<Option<&'static str>> {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        classify(&names, parents).into_iter().map(|r| r.map(HumanBone::name)).collect()
    }

    #[test]
    fn words_split_names() {
        assert_eq!(words("mixamorig:LeftUpLeg"), ["left", "up", "leg"]);
        assert_eq!(words("Skeleton_arm_joint_L__4_"), ["skeleton", "arm", "joint", "l", "4"]);
        assert_eq!(words("LHipJoint"), ["l", "hip", "joint"]);
        assert_eq!(words("spine_01"), ["spine", "01"]);
        assert_eq!(words("UpperArm.L"), ["upper", "arm", "l"]);
    }

    #[test]
    fn bandai_and_mixamo_skeletons() {
        let sk = crate::skeleton::Skeleton::jasper();
        let r = roles_of(&sk.joint_names.iter().map(|s| s.as_str()).collect::<Vec<_>>(), &sk.parents);
        let want = [
            "hips",
            "spine",
            "chest",
            "upperChest",
            "neck",
            "head",
            "leftShoulder",
            "leftUpperArm",
            "leftLowerArm",
            "leftHand",
            "rightShoulder",
            "rightUpperArm",
            "rightLowerArm",
            "rightHand",
            "leftUpperLeg",
            "leftLowerLeg",
            "leftFoot",
            "rightUpperLeg",
            "rightLowerLeg",
            "rightFoot",
        ];
        assert_eq!(r, want.iter().map(|s| Some(*s)).collect::<Vec<_>>());
        let bandai = [
            "Hips",
            "Spine",
            "Chest",
            "Neck",
            "Head",
            "Shoulder_L",
            "UpperArm_L",
            "LowerArm_L",
            "Hand_L",
            "Shoulder_R",
            "UpperArm_R",
            "LowerArm_R",
            "Hand_R",
            "UpperLeg_L",
            "LowerLeg_L",
            "Foot_L",
            "UpperLeg_R",
            "LowerLeg_R",
            "Foot_R",
        ];
        let parents = [-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 0, 16, 17];
        let r = roles_of(&bandai, &parents);
        assert_eq!(r[2], Some("chest"));
        assert_eq!(r[6], Some("leftUpperArm"));
        assert_eq!(r[17], Some("rightLowerLeg"));
        assert!(r.iter().all(|x| x.is_some()));
    }

    #[test]
    fn generic_chains_and_unreal_names() {
        // CesiumMan-like: generic torso / leg / arm chains, no joint named hips or head
        let names = [
            "Skeleton_torso_joint_1",
            "leg_joint_R_1",
            "leg_joint_R_2",
            "leg_joint_R_3",
            "leg_joint_R_5",
            "leg_joint_L_1",
            "leg_joint_L_2",
            "leg_joint_L_3",
            "leg_joint_L_5",
            "Skeleton_torso_joint_2",
            "torso_joint_3",
            "Skeleton_arm_joint_R",
            "Skeleton_arm_joint_R__2_",
            "Skeleton_arm_joint_R__3_",
            "Skeleton_arm_joint_L__4_",
            "Skeleton_arm_joint_L__3_",
            "Skeleton_arm_joint_L__2_",
            "Skeleton_neck_joint_1",
            "Skeleton_neck_joint_2",
        ];
        let parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 12, 10, 14, 15, 10, 17];
        let r = roles_of(&names, &parents);
        assert_eq!(r[0], Some("hips"));
        assert_eq!(r[1..5], [Some("rightUpperLeg"), Some("rightLowerLeg"), Some("rightFoot"), Some("rightToes")]);
        assert_eq!(r[9..11], [Some("spine"), Some("chest")]);
        assert_eq!(r[14..17], [Some("leftUpperArm"), Some("leftLowerArm"), Some("leftHand")]);
        assert_eq!(r[17..19], [Some("neck"), Some("head")]);
        let ue = [
            "root",
            "pelvis",
            "spine_01",
            "spine_02",
            "spine_03",
            "clavicle_l",
            "upperarm_l",
            "upperarm_twist_01_l",
            "lowerarm_l",
            "hand_l",
            "thigh_l",
            "calf_l",
            "foot_l",
            "ball_l",
            "ik_foot_l",
            "neck_01",
            "head",
        ];
        let parents = [-1, 0, 1, 2, 3, 4, 5, 6, 6, 8, 1, 10, 11, 12, 0, 4, 15];
        let r = roles_of(&ue, &parents);
        let want = [
            None,
            Some("hips"),
            Some("spine"),
            Some("chest"),
            Some("upperChest"),
            Some("leftShoulder"),
            Some("leftUpperArm"),
            None,
            Some("leftLowerArm"),
            Some("leftHand"),
            Some("leftUpperLeg"),
            Some("leftLowerLeg"),
            Some("leftFoot"),
            Some("leftToes"),
            None,
            Some("neck"),
            Some("head"),
        ];
        assert_eq!(r, want);
        // CMU: LHipJoint is a hip bone (not the hips), LowerBack starts the spine, fingers are not mapped
        let cmu = [
            "Hips",
            "LHipJoint",
            "LeftUpLeg",
            "LeftLeg",
            "LeftFoot",
            "LeftToeBase",
            "LowerBack",
            "Spine",
            "Spine1",
            "Neck",
            "Neck1",
            "Head",
            "LeftShoulder",
            "LeftArm",
            "LeftForeArm",
            "LeftHand",
            "LeftFingerBase",
            "LThumb",
        ];
        let parents = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 10, 8, 12, 13, 14, 15, 15];
        let r = roles_of(&cmu, &parents);
        assert_eq!(r[1], None);
        assert_eq!(r[2..6], [Some("leftUpperLeg"), Some("leftLowerLeg"), Some("leftFoot"), Some("leftToes")]);
        assert_eq!(r[6..9], [Some("spine"), Some("chest"), Some("upperChest")]);
        assert_eq!(r[9..12], [Some("neck"), None, Some("head")]);
        assert_eq!(r[13..18], [Some("leftUpperArm"), Some("leftLowerArm"), Some("leftHand"), None, None]);
        // the other CMU naming (hip / knee / ankle, collar / shoulder / elbow / wrist)
        let cmu2 = [
            "Hips",
            "LHipJoint",
            "LeftHip",
            "LeftKnee",
            "LeftAnkle",
            "LeftToe",
            "lowerback",
            "Chest",
            "Chest2",
            "lowerneck",
            "Neck",
            "Head",
            "LeftCollar",
            "LeftShoulder",
            "LeftElbow",
            "LeftWrist",
            "lhand",
            "LFingers",
        ];
        let r = roles_of(&cmu2, &parents);
        let want = [
            Some("hips"),
            None,
            Some("leftUpperLeg"),
            Some("leftLowerLeg"),
            Some("leftFoot"),
            Some("leftToes"),
            Some("spine"),
            Some("chest"),
            Some("upperChest"),
            Some("neck"),
            None,
            Some("head"),
            Some("leftShoulder"),
            Some("leftUpperArm"),
            Some("leftLowerArm"),
            Some("leftHand"),
            None,
            None,
        ];
        assert_eq!(r, want);
        // RobotExpressive: IK feet parented to the root, above their legs in the hierarchy
        let robot = ["Bone", "Foot.L", "Body", "Hips", "UpperLeg.L", "LowerLeg.L"];
        let r = roles_of(&robot, &[-1, 0, 0, 2, 3, 4]);
        assert_eq!(r, [None, Some("leftFoot"), None, Some("hips"), Some("leftUpperLeg"), Some("leftLowerLeg")]);
    }
}
