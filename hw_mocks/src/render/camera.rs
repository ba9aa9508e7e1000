//! The renderer as a capture backend: implements `aod_stages::stage::capture::FrameSource`,
//! so the capture stage fills its loaned shared-memory frame straight from the ray caster.

use super::{Renderer, Resolution, SceneConfig};
use aod_stages::pose::TcpPose;
use aod_stages::pose::camera_from_tcp;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A synthetic RGB-D camera mounted on the arm's flange as the scene's `[camera] mount` says:
/// TCP pose in, the world rendered from TCP × mount out (RGB8 + Z16).
///
/// For one trial of a world ([`SyntheticCamera::trial`]) it is also the cell's errors that
/// the loop cannot see: the camera truly sits at `mount × hand-eye error` (drawn once per
/// trial), and the arm truly stands at `TCP × arrival error` (drawn per frame) while it
/// reports the TCP pose that the loop is given.
#[derive(Debug, Clone)]
pub struct SyntheticCamera {
    renderer: Renderer,
    mount: Isometry3<f64>,
    /// The true mount: `mount`, or off it by the trial's hand-eye error.
    true_mount: Isometry3<f64>,
    /// The arrival error's seed and ranges (metres, degrees), when the trial has one.
    arrival: Option<(u64, f64, f64)>,
}

/// A small rigid motion: each translation axis uniform ± `m` metres, each component of the
/// rotation vector uniform ± `deg` degrees.
fn perturbation(rng: &mut Pcg64Mcg, m: f64, deg: f64) -> Isometry3<f64> {
    let mut draw = |range: f64| {
        if range > 0.0 {
            rng.random_range(-range..=range)
        } else {
            0.0
        }
    };
    let t = Vector3::new(draw(m), draw(m), draw(m));
    let r = Vector3::new(draw(deg), draw(deg), draw(deg)).map(f64::to_radians);
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r))
}

/// The generator of a trial's draw `stream` (`step` for the arrival errors).
fn trial_rng(seed: u64, stream: u64) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(
        super::world::splitmix(seed ^ 0x6361_6d65_7261) ^ super::world::splitmix(stream),
    )
}

impl SyntheticCamera {
    /// A camera rendering `scene` at `resolution`, mounted as the scene says (validated
    /// scenes always have a finite mount).
    pub fn new(scene: &SceneConfig, resolution: Resolution) -> Result<Self, super::RenderError> {
        let mount = scene
            .camera
            .mount
            .isometry()
            .map_err(|e| super::RenderError::Pose(format!("camera.mount: {e}")))?;
        Ok(SyntheticCamera {
            renderer: Renderer::new(scene, resolution)?,
            mount,
            true_mount: mount,
            arrival: None,
        })
    }

    /// The camera of trial `seed` of `world`: the world's trial ([`SceneConfig::trial`]),
    /// the frames' noise drawn from the seed ([`SyntheticCamera::with_trial_seed`]), the
    /// hand-eye error and the arm's arrival error of its `[randomise]`. A world without
    /// `[randomise]` is one trial: its camera is [`SyntheticCamera::new`]'s, whatever the
    /// seed. The same seed gives the same camera (`aod run` and the study share it).
    pub fn trial(
        world: &SceneConfig,
        seed: u64,
        resolution: Resolution,
    ) -> Result<Self, super::RenderError> {
        let Some(r) = world.randomise else {
            return Self::new(world, resolution);
        };
        let scene = world.trial(seed)?;
        let mut cam = Self::new(&scene, resolution)?.with_trial_seed(seed);
        let error = perturbation(&mut trial_rng(seed, u64::MAX), r.hand_eye_m, r.hand_eye_deg);
        cam.true_mount = cam.mount * error;
        if r.arrival_m > 0.0 || r.arrival_deg > 0.0 {
            cam.arrival = Some((seed, r.arrival_m, r.arrival_deg));
        }
        Ok(cam)
    }

    /// Where the camera truly sits on the flange (*camera → TCP*): [`SyntheticCamera::mount`]
    /// off by the trial's hand-eye error.
    pub fn true_mount(&self) -> Isometry3<f64> {
        self.true_mount
    }

    /// The same camera for one trial ([`SceneConfig::trial`]): every frame's noise is drawn
    /// from `(seed, step)` as well as the scene's `noise.seed`, so two trials of one world
    /// see different noise and a trial sees the same noise at the same step again
    /// ([`Renderer::set_trial_seed`]).
    pub fn with_trial_seed(mut self, seed: u64) -> Self {
        self.renderer.set_trial_seed(Some(seed));
        self
    }

    /// The camera's pose in the TCP frame (*camera → TCP*) as the world's file mounts it:
    /// what a calibrated loop believes.
    pub fn mount(&self) -> Isometry3<f64> {
        self.mount
    }

    /// The renderer inside.
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }
}

impl FrameSource for SyntheticCamera {
    fn geometry(&self) -> FrameGeometry {
        self.renderer.geometry()
    }

    fn draw(&mut self, pose: &TcpPose, step: u64, frame: FrameBuf<'_>) -> Result<(), CaptureError> {
        let camera = match self.arrival {
            Some((seed, m, deg)) => {
                let arrived = perturbation(&mut trial_rng(seed, step), m, deg);
                aod_stages::pose::tcp_to_isometry(pose) * arrived * self.true_mount
            }
            None => camera_from_tcp(pose, &self.true_mount),
        };
        self.renderer.set_frame_index(step);
        self.renderer
            .render_into_bytes(frame.rgb, frame.depth, &camera)
            .map(|_| ())
            .map_err(|e| match e {
                super::RenderError::BufferSize { got, need, .. } => {
                    CaptureError::BufferSize { got, need }
                }
                other => CaptureError::Source(other.to_string()),
            })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use aod_stages::domain::Hemisphere;
    use aod_stages::pose::{camera_pose, tcp_pose};
    use nalgebra::Vector3;

    #[test]
    fn fills_a_frame_from_a_tcp_pose() {
        let scene = SceneConfig::from_toml_str(
            "name = 't'\nradius = 0.375\nbrick = { position = [0.0, -0.3, 0.0], stud_pitch = 0.016 }\n\
             camera = { mount = { translation = [0.0, 0.07, 0.05], rotation = [0.0, 0.0, 0.1] } }\n",
            "t.toml",
        )
        .unwrap();
        let hand_eye = scene.camera.mount.isometry().unwrap();
        let mut cam = SyntheticCamera::new(&scene, Resolution::VGA).unwrap();
        assert_eq!(cam.mount(), hand_eye);
        let g = cam.geometry();
        assert_eq!((g.width, g.height), (640, 480));
        let h = Hemisphere::new(0.375, Vector3::new(0.0, -0.3, 0.0)).unwrap();
        let cell = h.cell_at_degrees(36.0, 288.0);
        let tcp = tcp_pose(&camera_pose(&h, cell, &Vector3::z()).unwrap(), &hand_eye);
        let mut rgb = vec![0u8; g.rgb_len()];
        let mut depth = vec![0u8; g.depth_len()];
        cam.fill(&tcp, 3, &mut rgb, &mut depth).unwrap();
        // The brick is at the centre of the picture, the radius (less its half height) away.
        let i = 240 * 640 + 320;
        let z = f64::from(u16::from_le_bytes([depth[2 * i], depth[2 * i + 1]])) * g.depth_scale;
        assert!((z - 0.375).abs() < 0.02, "{z}");
        // Red: the brick (lit or, since the rasteriser lets studs shadow the brick's top,
        // in a stud's shadow: the ray caster's shadow rays start inside the brick's bounds
        // and miss its studs).
        let px = &rgb[i * 3..i * 3 + 3];
        assert!(px[0] > 2 * px[1].max(px[2]).max(1) && px[0] > 50, "{px:?}");
        // Trials: the same trial seed and step give the same frame, another trial seed (or
        // none) other noise; the picture is the same but for the noise.
        let frame = |cam: &mut SyntheticCamera, step: u64| {
            let mut rgb = vec![0u8; g.rgb_len()];
            let mut depth = vec![0u8; g.depth_len()];
            cam.fill(&tcp, step, &mut rgb, &mut depth).unwrap();
            (rgb, depth)
        };
        let mut noisy = scene.clone();
        noisy.noise.rgb_sigma = 2.0;
        noisy.noise.depth_sigma_mm = 2.0;
        let mut plain = SyntheticCamera::new(&noisy, Resolution::VGA).unwrap();
        let mut t1 = SyntheticCamera::new(&noisy, Resolution::VGA)
            .unwrap()
            .with_trial_seed(1);
        let mut t2 = SyntheticCamera::new(&noisy, Resolution::VGA)
            .unwrap()
            .with_trial_seed(2);
        let (a, b) = (frame(&mut t1, 5), frame(&mut t1, 5));
        assert_eq!(a, b);
        let c = frame(&mut t2, 5);
        let p = frame(&mut plain, 5);
        assert_ne!(a, c);
        assert_ne!(a, p);
        assert_ne!(a, frame(&mut t1, 6));
        let mean =
            a.0.iter()
                .zip(&c.0)
                .map(|(x, y)| (f64::from(*x) - f64::from(*y)).abs())
                .sum::<f64>()
                / a.0.len() as f64;
        assert!(mean > 0.5 && mean < 4.0, "{mean}");
        let mut short = vec![0u8; 10];
        assert!(matches!(
            cam.fill(&tcp, 4, &mut short, &mut depth),
            Err(CaptureError::BufferSize { got, .. }) if got == 10 + depth.len()
        ));
    }

    /// A world of radius 0.375 with a distractor and `[randomise]` set to `table`.
    fn world(table: &str) -> SceneConfig {
        SceneConfig::from_toml_str(
            &format!(
                "name = 'w'\nradius = 0.375\nbrick = {{ position = [0.0, -0.3, 0.0], stud_pitch = 0.008 }}\n\
                 noise = {{ rgb_sigma = 2.0, depth_sigma_mm = 1.0, seed = 3 }}\n\
                 [[distractors]]\nposition = [0.05, -0.3, 0.0]\nstuds = [2, 2]\n\
                 [randomise]\n{table}"
            ),
            "w.toml",
        )
        .unwrap()
    }

    /// The frame `cam` draws at step `step` from the TCP pose that puts the calibrated camera
    /// at (e 54°, a 90°).
    fn shot(cam: &mut SyntheticCamera, step: u64) -> (Vec<u8>, Vec<u8>) {
        let h = Hemisphere::new(0.375, Vector3::new(0.0, -0.3, 0.0)).unwrap();
        let pose = camera_pose(&h, h.cell_at_degrees(54.0, 90.0), &Vector3::z()).unwrap();
        let tcp = tcp_pose(&pose, &cam.mount());
        let g = cam.geometry();
        let (mut rgb, mut depth) = (vec![0u8; g.rgb_len()], vec![0u8; g.depth_len()]);
        cam.fill(&tcp, step, &mut rgb, &mut depth).unwrap();
        (rgb, depth)
    }

    const SMALL: Resolution = Resolution {
        width: 160,
        height: 120,
    };

    #[test]
    fn a_trial_is_its_seed_the_same_seed_the_same_frames() {
        let w =
            world("placement_m = 0.004\nyaw_deg = 5.0\nhand_eye_m = 0.001\narrival_m = 0.0001\n");
        let mut a = SyntheticCamera::trial(&w, 7, SMALL).unwrap();
        let mut b = SyntheticCamera::trial(&w, 7, SMALL).unwrap();
        let mut c = SyntheticCamera::trial(&w, 8, SMALL).unwrap();
        assert_eq!(shot(&mut a, 2), shot(&mut b, 2));
        assert_ne!(shot(&mut a, 2), shot(&mut c, 2));
        assert_eq!(a.renderer().scene(), &w.trial(7).unwrap());
    }

    #[test]
    fn a_world_without_randomise_is_one_trial() {
        let mut w = world("");
        w.randomise = None;
        let mut plain = SyntheticCamera::new(&w, SMALL).unwrap();
        let mut t = SyntheticCamera::trial(&w, 99, SMALL).unwrap();
        assert_eq!(shot(&mut plain, 4), shot(&mut t, 4));
        assert_eq!(t.renderer().trial_seed(), None);
    }

    #[test]
    fn the_hand_eye_error_moves_the_true_mount_within_its_ranges_once_per_trial() {
        let w = world("hand_eye_m = 0.001\nhand_eye_deg = 0.3\n");
        let cam = SyntheticCamera::trial(&w, 5, SMALL).unwrap();
        let off = cam.mount().inverse() * cam.true_mount();
        let t = off.translation.vector;
        assert!(t.norm() > 0.0, "drawn");
        assert!(t.iter().all(|x| x.abs() <= 0.001 + 1e-12), "{t}");
        assert!(off.rotation.angle().to_degrees() <= 0.3 * 3f64.sqrt() + 1e-9);
        assert_eq!(
            SyntheticCamera::trial(&w, 5, SMALL).unwrap().true_mount(),
            cam.true_mount()
        );
        assert_ne!(
            SyntheticCamera::trial(&w, 6, SMALL).unwrap().true_mount(),
            cam.true_mount()
        );
        // Without one the camera sits where it is calibrated.
        let exact = SyntheticCamera::trial(&world("placement_m = 0.004\n"), 5, SMALL).unwrap();
        assert_eq!(exact.true_mount(), exact.mount());
    }

    #[test]
    fn the_arrival_error_is_drawn_per_frame() {
        let errs = "arrival_m = 0.002\narrival_deg = 0.2\n";
        let w = world(errs);
        let mut still = world("");
        still.noise.rgb_sigma = 0.0;
        still.noise.depth_sigma_mm = 0.0;
        let mut moving = still.clone();
        moving.randomise = w.randomise;
        let mut exact = SyntheticCamera::trial(&still, 3, SMALL).unwrap();
        let mut off = SyntheticCamera::trial(&moving, 3, SMALL).unwrap();
        // Noise-free, the exact arm draws the same frame at every step; the arm that
        // arrives off where it reports draws another at each.
        assert_eq!(shot(&mut exact, 1).1, shot(&mut exact, 2).1);
        let (d1, d2) = (shot(&mut off, 1).1, shot(&mut off, 2).1);
        assert_ne!(d1, d2);
        assert_ne!(d1, shot(&mut exact, 1).1);
        assert_eq!(d1, shot(&mut off, 1).1);
    }
}

/// The `[capture]` settings of the rendered camera, as a pipeline config spells them:
/// `scene` (a `config/scenes/*.toml` file, relative to the config's directory), `width`,
/// `height`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSourceConfig {
    /// The scene file.
    pub scene: std::path::PathBuf,
    /// Width, pixels.
    #[serde(default = "default_width")]
    pub width: u32,
    /// Height, pixels.
    #[serde(default = "default_height")]
    pub height: u32,
}

fn default_width() -> u32 {
    640
}
fn default_height() -> u32 {
    480
}

impl RenderSourceConfig {
    /// Loads the scene (relative paths against `base`) and builds the camera.
    pub fn build(&self, base: &std::path::Path) -> Result<SyntheticCamera, super::RenderError> {
        let path = if self.scene.is_relative() {
            base.join(&self.scene)
        } else {
            self.scene.clone()
        };
        let scene = SceneConfig::load(&path)?;
        SyntheticCamera::new(
            &scene,
            Resolution {
                width: self.width,
                height: self.height,
            },
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod config_tests {
    use super::*;

    #[test]
    fn builds_from_a_config_table() {
        let c: RenderSourceConfig = toml::from_str("scene = 'scenes/s3.toml'\n").unwrap();
        let base = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let cam = c.build(&base).unwrap();
        assert_eq!((cam.geometry().width, cam.geometry().height), (640, 480));
        assert_eq!(cam.renderer().scene().name, "s3");
        let missing: RenderSourceConfig = toml::from_str("scene = 'nope.toml'\n").unwrap();
        let e = missing.build(&base).unwrap_err().to_string();
        assert!(e.contains("nope.toml"), "{e}");
        assert!(toml::from_str::<RenderSourceConfig>("scene = 'a'\nfov = 3\n").is_err());
    }
}
