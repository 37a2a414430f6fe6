//! Watching a policy walk: [`record`] runs episodes of one or more policies
//! on one terrain and seed and keeps every frame (each link's pose, the
//! treat and its ring, contacts, reward terms, the curriculum distance),
//! with the terrain's heightfield and the robot's URDF visuals, as an
//! [`EpisodeFile`] (`episode.json`, format `pedigree-episode` v1, the
//! schema in `web/README.md`). [`write_page`] writes it beside `index.html`,
//! a self-contained player (three.js from the npm registry, bundled at
//! build time and inlined): nothing is fetched when the page opens, so it
//! works from a headless training box copied to a laptop.

//!
//! * [`format`]: the episode file, its parts and its checks;
//! * [`recording`]: running the episodes ([`record`], [`Policy`]);
//! * [`page`]: the self-contained player page ([`write_page`]);
//! * [`mesh`]: the robot's meshes, decimated to the page's budget.

pub mod format;
pub mod mesh;
pub mod page;
pub mod recording;

pub use format::*;
pub use mesh::MeshData;
pub use page::{page_html, write_page};
pub use recording::{env_for, record, Policy};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::page::{JSON_SLOT, JS_SLOT, VIEWER_JS};
    use crate::recording::link_order;
    use pedigree_proto::EnvConfig;
    use pedigree_sim::VecEnv;

    fn cfg() -> EnvConfig {
        let mut c = EnvConfig::default();
        c.task.episode_s = 1.0;
        env_for(&c, "rough:0.5".parse().unwrap(), 5).unwrap()
    }

    #[test]
    fn the_json_round_trips_and_matches_the_simulators_own_poses() {
        let cfg = cfg();
        let file = record(&cfg, &[Policy::Zero], 1.5).unwrap();
        let text = serde_json::to_string(&file).unwrap();
        let back: EpisodeFile = serde_json::from_str(&text).unwrap();
        assert_eq!(back, file);
        back.validate().unwrap();
        let ep = &back.episodes[0];
        assert_eq!(ep.frames, (1.5 / cfg.policy_dt()).round() as usize + 1);
        // A 1 s episode ends at least once within 1.5 s.
        assert!(ep.resets.len() >= 2, "{:?}", ep.resets);
        // The simulator, stepped alike, is where the file says it is.
        let mut env = VecEnv::new(cfg.clone()).unwrap();
        let order = link_order(&env);
        assert_eq!(
            back.robot.links[0].name,
            env.robot().links[env.robot().root_link()].name
        );
        let mut obs = vec![0.0; env.obs_dim()];
        let zero = vec![0.0; env.action_dim()];
        let links = back.robot.links.len();
        for frame in 0..ep.frames {
            if frame > 0 {
                env.env_mut(0).step(&zero, &mut obs);
            }
            let poses = env.envs()[0].link_poses(env.world_of(0));
            for (k, &i) in order.iter().enumerate() {
                let got = ep.pose(frame, links, k);
                for (a, b) in got.iter().zip(&poses[i]) {
                    assert!(
                        (a - b).abs() <= 1e-4,
                        "frame {frame} link {k}: {got:?} vs {:?}",
                        poses[i]
                    );
                }
            }
            let t = env.envs()[0].treat();
            assert!((ep.treat[2 * frame] - t[0]).abs() <= 1e-4);
            assert!((ep.d[frame] - env.envs()[0].curriculum().distance()).abs() <= 1e-4);
        }
        // The standing pup touches the ground with its feet.
        assert!(ep.contacts.iter().any(|c| !c.is_empty()));
        // Visuals came from the URDF: the base is a box.
        assert!(matches!(
            back.robot.links[0].visuals[0].shape,
            Shape::Box { .. }
        ));
    }

    #[test]
    fn twenty_seconds_stay_under_a_few_megabytes() {
        let mut base = EnvConfig::default();
        base.task.episode_s = 20.0;
        let cfg = env_for(&base, "rough:0.5".parse().unwrap(), 1).unwrap();
        let file = record(&cfg, &[Policy::Zero], 20.0).unwrap();
        let json = serde_json::to_string(&file).unwrap().len();
        let html = page_html(&file).unwrap().len();
        eprintln!("20 s recording: episode.json {json} bytes, index.html {html} bytes");
        assert!(json < 3 << 20, "{json}");
        assert!(html < 4 << 20, "{html}");
    }

    #[test]
    fn the_page_inlines_the_player_and_escapes_the_json() {
        let mut file = record(&cfg(), &[Policy::Zero], 0.2).unwrap();
        file.title = "</script><!--<script>".into();
        let html = page_html(&file).unwrap();
        assert!(!html.contains(JS_SLOT) && !html.contains(JSON_SLOT));
        assert!(!html.contains("</script><!--"));
        assert!(html.contains("\\u003c/script>\\u003c!--"));
        // Nothing to fetch: no http(s) URL outside the inlined code's strings
        // is needed, and the player is inside.
        assert!(html.contains(VIEWER_JS));
        let bad = "episode.json v0";
        let mut broken = file.clone();
        broken.episodes[0].d.pop();
        let e = broken.validate().unwrap_err().to_string();
        assert!(e.contains("episodes[0].d"), "{e} ({bad})");
    }
}
