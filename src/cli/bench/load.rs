//! The loads of `aod bench --load`: the pipeline's own (`cpu:N`, `memory:N`) and the one
//! only the CLI can build, `detector:MODEL`: the YOLO detector on ONNX Runtime (the pipeline
//! knows no detector) running flat out on a rendered 1280x720 frame beside the loop.

use anyhow::{Context, bail};
use aod_pipeline::bench::{Load, Running, parse_builtin};
use aod_stages::yolo::DetectorConfig;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// Parses one `--load` spec; a `detector:` model path is relative to the working directory
/// and is loaded once here, so a bad model or a missing runtime is refused before any case.
pub fn parse(spec: &str, config: &Path) -> anyhow::Result<Arc<dyn Load>> {
    if let Some(builtin) = parse_builtin(spec) {
        return builtin.map_err(anyhow::Error::msg);
    }
    match spec.split_once(':') {
        Some(("detector", model)) if !model.is_empty() => {
            let load = DetectorLoad::new(PathBuf::from(model), config)
                .with_context(|| format!("load {spec:?}"))?;
            Ok(Arc::new(load))
        }
        _ => bail!("load {spec:?}: expected cpu:N, memory:N or detector:MODEL"),
    }
}

/// `detector:MODEL`: one detector session, one intra-op thread per CPU it is given (every
/// CPU when unpinned), detecting in the same frame over and over.
#[derive(Debug, Clone)]
pub struct DetectorLoad {
    model: PathBuf,
    frame: Arc<super::detector::Frame>,
}

impl DetectorLoad {
    fn new(model: PathBuf, config: &Path) -> anyhow::Result<Self> {
        let frame = super::detector::Frame::rendered(config, 1280, 720)?;
        // Refused here rather than in a case: the runtime and the model must load.
        crate::hardware::load_detector(&DetectorConfig::new(&model))
            .with_context(|| format!("loading {}", model.display()))?;
        Ok(DetectorLoad {
            model,
            frame: Arc::new(frame),
        })
    }
}

impl Load for DetectorLoad {
    fn label(&self) -> String {
        let name = self.model.file_name().map_or_else(
            || self.model.display().to_string(),
            |n| n.to_string_lossy().into(),
        );
        format!("detector:{name}")
    }

    fn start(&self, cpus: &[usize]) -> Result<Running, String> {
        let threads = if cpus.is_empty() {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            cpus.len()
        };
        let mut config = DetectorConfig::new(&self.model);
        config.threads = threads;
        let frame = self.frame.clone();
        Running::spawn(
            &self.label(),
            1,
            cpus,
            Arc::new(move |_, stop, work| {
                // Loaded in the worker, so ONNX Runtime's threads inherit its normal priority
                // and its CPUs.
                let mut det = crate::hardware::load_detector(&config).map_err(|e| e.to_string())?;
                while !stop.load(Ordering::Relaxed) {
                    det.detect(&frame.view()).map_err(|e| e.to_string())?;
                    work.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            }),
        )
    }
}
