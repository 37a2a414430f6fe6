//! The physical state read back and the observation written from it.

use super::*;

impl PupEnv {
    pub(super) fn yaw(&self) -> f32 {
        let fwd = self.state.rot * Vector::X;
        fwd.y.atan2(fwd.x)
    }

    pub(super) fn treat_distance(&self) -> f32 {
        let dx = self.treat[0] - self.state.pos.x;
        let dy = self.treat[1] - self.state.pos.y;
        (dx * dx + dy * dy).sqrt()
    }

    pub(super) fn read_state(&mut self, world: &PhysicsWorld) {
        let base = &world.bodies[self.robot.base];
        self.state.pos = base.translation();
        self.state.rot = *base.rotation();
        self.state.linvel = base.linvel();
        self.state.angvel = base.angvel();
        self.robot
            .read_joints(world, &mut self.state.q, &mut self.state.qd);
    }

    /// Writes the current observation (layout in `pedigree_proto::obs`).
    pub fn write_obs(&self, obs: &mut [f32]) {
        let s = &self.state;
        let inv = s.rot.inverse();
        let gravity = inv * Vector::NEG_Z;
        let lin = inv * s.linvel;
        let ang = inv * s.angvel;
        let mut k = 0;
        let mut put = |v: f32| {
            obs[k] = v;
            k += 1;
        };
        for v in [gravity.x, gravity.y, gravity.z] {
            put(v);
        }
        for v in [lin.x, lin.y, lin.z] {
            put(v * scales::LIN_VEL);
        }
        for v in [ang.x, ang.y, ang.z] {
            put(v * scales::ANG_VEL);
        }
        for (q, spec) in s.q.iter().zip(&self.model.joints) {
            put((q - spec.default_pos) * scales::JOINT_POS);
        }
        for qd in &s.qd {
            put(qd * scales::JOINT_VEL);
        }
        for a in &self.last_action {
            put(*a);
        }
        let yaw = self.yaw();
        let (sin, cos) = yaw.sin_cos();
        let dx = self.treat[0] - s.pos.x;
        let dy = self.treat[1] - s.pos.y;
        put((cos * dx + sin * dy) * scales::TREAT);
        put((-sin * dx + cos * dy) * scales::TREAT);
        put((dx * dx + dy * dy).sqrt() * scales::TREAT);
        let (nx, ny) = (self.layout.scan_nx, self.layout.scan_ny);
        let spacing = self.cfg.obs.scan_spacing;
        for i in 0..nx {
            let fx = (i as f32 - 0.5 * (nx as f32 - 1.0)) * spacing;
            for j in 0..ny {
                let fy = (j as f32 - 0.5 * (ny as f32 - 1.0)) * spacing;
                let wx = s.pos.x + cos * fx - sin * fy;
                let wy = s.pos.y + sin * fx + cos * fy;
                let h = s.pos.z - scales::HEIGHT_OFFSET - self.map.height_at(wx, wy);
                put(h.clamp(-1.0, 1.0) * scales::HEIGHT);
            }
        }
        debug_assert_eq!(k, self.layout.obs_dim());
    }
}
