//! The observation layout: order, sizes and scales of every field of a
//! pup's observation vector, and the hash that processes compare at connect.
//!
//! | field            | len       | scale | meaning                                          |
//! |------------------|-----------|-------|--------------------------------------------------|
//! | projected_gravity| 3         | 1     | gravity direction in the base frame              |
//! | base_lin_vel     | 3         | 2     | base linear velocity, base frame, m/s            |
//! | base_ang_vel     | 3         | 0.25  | base angular velocity, base frame, rad/s         |
//! | joint_pos        | J         | 1     | joint angle − default angle q0, rad              |
//! | joint_vel        | J         | 0.05  | joint velocity, rad/s                            |
//! | last_action      | J         | 1     | the previous action (raw policy output, clipped) |
//! | treat_pos        | 2         | 0.2   | treat − base in the yaw frame (x fwd, y left), m |
//! | treat_dist       | 1         | 0.2   | horizontal distance to the treat, m              |
//! | height_scan      | nx·ny     | 5     | base height − 0.3 − terrain height, clipped to ±1 m, row-major (x outer) in the yaw frame |
//!
//! Observed value = raw value × scale. The hash covers the version, every
//! field's name, length and scale, the scan grid and the robot (its
//! actuated joints' names in order), so any change to the order or content
//! changes it, and a policy of one robot is refused on another with the
//! same joint count.

use serde::{Deserialize, Serialize};

/// Bumped whenever the meaning of a field changes without its shape
/// changing. 2: the hash covers the robot's joint names.
pub const OBS_LAYOUT_VERSION: u32 = 2;

/// One named slice of the observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsField {
    /// Field name (see the module table).
    pub name: &'static str,
    /// First index in the observation vector.
    pub offset: usize,
    /// Number of values.
    pub len: usize,
    /// Multiplier applied to the raw physical value.
    pub scale: f32,
}

/// The shape of a pup observation: joints and height-scan grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsLayout {
    /// Number of actuated joints (the action size too).
    pub num_joints: usize,
    /// Height-scan points along the base's forward axis.
    pub scan_nx: usize,
    /// Height-scan points along the base's left axis.
    pub scan_ny: usize,
    /// Spacing of the scan grid in millimetres (an integer, so it hashes exactly).
    pub scan_spacing_mm: u32,
    /// The robot: [`robot_fingerprint`] of its actuated joints' names.
    pub robot: u64,
}

/// FNV-1a of the joint names in order, each ended by a newline: which
/// robot (and which joint is which action) a layout is for.
pub fn robot_fingerprint<S: AsRef<str>>(joint_names: &[S]) -> u64 {
    let mut text = String::new();
    for n in joint_names {
        text.push_str(n.as_ref());
        text.push('\n');
    }
    fnv1a64(text.as_bytes())
}

/// Raw-to-observed scales, one per field kind (documented in the module table).
pub mod scales {
    /// Base linear velocity.
    pub const LIN_VEL: f32 = 2.0;
    /// Base angular velocity.
    pub const ANG_VEL: f32 = 0.25;
    /// Joint position offset.
    pub const JOINT_POS: f32 = 1.0;
    /// Joint velocity.
    pub const JOINT_VEL: f32 = 0.05;
    /// Treat position and distance.
    pub const TREAT: f32 = 0.2;
    /// Height scan.
    pub const HEIGHT: f32 = 5.0;
    /// Height-scan offset subtracted from the base height, metres.
    pub const HEIGHT_OFFSET: f32 = 0.3;
}

impl ObsLayout {
    /// Every field in order with its offset.
    pub fn fields(&self) -> Vec<ObsField> {
        let j = self.num_joints;
        let spec: [(&'static str, usize, f32); 9] = [
            ("projected_gravity", 3, 1.0),
            ("base_lin_vel", 3, scales::LIN_VEL),
            ("base_ang_vel", 3, scales::ANG_VEL),
            ("joint_pos", j, scales::JOINT_POS),
            ("joint_vel", j, scales::JOINT_VEL),
            ("last_action", j, 1.0),
            ("treat_pos", 2, scales::TREAT),
            ("treat_dist", 1, scales::TREAT),
            ("height_scan", self.scan_nx * self.scan_ny, scales::HEIGHT),
        ];
        let mut offset = 0;
        spec.into_iter()
            .map(|(name, len, scale)| {
                let f = ObsField {
                    name,
                    offset,
                    len,
                    scale,
                };
                offset += len;
                f
            })
            .collect()
    }

    /// The field called `name`, if any.
    pub fn field(&self, name: &str) -> Option<ObsField> {
        self.fields().into_iter().find(|f| f.name == name)
    }

    /// Length of the whole observation vector.
    pub fn obs_dim(&self) -> usize {
        self.fields().iter().map(|f| f.len).sum()
    }

    /// Length of the action vector.
    pub fn action_dim(&self) -> usize {
        self.num_joints
    }

    /// The canonical text the hash is taken of.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "pedigree-obs v{OBS_LAYOUT_VERSION}; robot {:016x}; scan {}x{} @{}mm;",
            self.robot, self.scan_nx, self.scan_ny, self.scan_spacing_mm
        );
        for f in self.fields() {
            s.push_str(&format!(" {}[{}]x{};", f.name, f.len, f.scale));
        }
        s
    }

    /// 64-bit FNV-1a of [`ObsLayout::describe`]: stable across builds and
    /// machines, cheap to compare at connect.
    pub fn hash(&self) -> u64 {
        fnv1a64(self.describe().as_bytes())
    }
}

/// 64-bit FNV-1a; chosen because it is fixed by its spec and needs no crate.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pup() -> ObsLayout {
        ObsLayout {
            num_joints: 12,
            scan_nx: 11,
            scan_ny: 11,
            scan_spacing_mm: 150,
            robot: robot_fingerprint(&["fl_hip", "fl_thigh", "fl_calf"]),
        }
    }

    #[test]
    fn fields_tile_the_vector_in_documented_order() {
        let l = pup();
        let f = l.fields();
        let names: Vec<_> = f.iter().map(|f| f.name).collect();
        assert_eq!(
            names,
            [
                "projected_gravity",
                "base_lin_vel",
                "base_ang_vel",
                "joint_pos",
                "joint_vel",
                "last_action",
                "treat_pos",
                "treat_dist",
                "height_scan"
            ]
        );
        for w in f.windows(2) {
            assert_eq!(w[0].offset + w[0].len, w[1].offset);
        }
        assert_eq!(l.obs_dim(), 9 + 36 + 3 + 121);
        assert_eq!(l.field("treat_pos").unwrap().offset, 45);
    }

    #[test]
    fn hash_changes_with_shape_and_is_stable() {
        let a = pup();
        assert_eq!(a.hash(), pup().hash());
        let mut b = a;
        b.scan_nx = 9;
        assert_ne!(a.hash(), b.hash());
        let mut c = a;
        c.scan_spacing_mm = 100;
        assert_ne!(a.hash(), c.hash());
        // Another robot with as many joints, or the same joints reordered.
        let mut d = a;
        d.robot = robot_fingerprint(&["FR_hip_joint", "FR_upper_joint", "FR_lower_joint"]);
        assert_ne!(a.hash(), d.hash());
        assert_ne!(
            robot_fingerprint(&["a", "b"]),
            robot_fingerprint(&["b", "a"])
        );
        assert_ne!(
            robot_fingerprint(&["ab", "c"]),
            robot_fingerprint(&["a", "bc"])
        );
        // FNV-1a reference values.
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
    }
}
