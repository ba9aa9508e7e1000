//! The renderer as a capture backend: implements `aod_stages::stage::capture::FrameSource`,
//! so the capture stage fills its loaned shared-memory frame straight from the ray caster.

use super::{Renderer, Resolution, SceneConfig};
use aod_stages::pose::TcpPose;
use aod_stages::pose::camera_from_tcp;
use aod_stages::stage::capture::{CaptureError, FrameBuf, FrameGeometry, FrameSource};
use nalgebra::Isometry3;

/// A synthetic RGB-D camera mounted on the arm's flange as the scene's `[camera] mount` says:
/// TCP pose in, the world rendered from TCP × mount out (RGB8 + Z16).
#[derive(Debug, Clone)]
pub struct SyntheticCamera {
    renderer: Renderer,
    mount: Isometry3<f64>,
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
        })
    }

    /// The same camera for one trial ([`SceneConfig::trial`]): every frame's noise is drawn
    /// from `(seed, step)` as well as the scene's `noise.seed`, so two trials of one world
    /// see different noise and a trial sees the same noise at the same step again
    /// ([`Renderer::set_trial_seed`]).
    pub fn with_trial_seed(mut self, seed: u64) -> Self {
        self.renderer.set_trial_seed(Some(seed));
        self
    }

    /// The camera's pose in the TCP frame (*camera → TCP*).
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
        let camera = camera_from_tcp(pose, &self.mount);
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
