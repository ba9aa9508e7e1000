//! deploy/: the systemd units start commands this binary has, with flags it accepts, keep
//! shared memory (RemoveIPC=no, no private /tmp), and name the config path install.sh writes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

fn deploy() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy")
}

fn exec_start(unit: &str) -> Vec<String> {
    let text = std::fs::read_to_string(deploy().join("systemd").join(unit)).unwrap();
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .unwrap_or_else(|| panic!("{unit}: no ExecStart"));
    line.split_whitespace().map(str::to_string).collect()
}

#[test]
fn units_run_real_subcommands_and_keep_shared_memory() {
    let install = std::fs::read_to_string(deploy().join("install.sh")).unwrap();
    for unit in ["aod.service", "aod-stage@.service", "aod-mock-ur.service"] {
        let args = exec_start(unit);
        assert_eq!(args[0], "/usr/local/bin/aod", "{unit}");
        assert!(install.contains(unit), "install.sh does not install {unit}");
        // The subcommand and its flags exist: clap refuses an unknown flag before `--help`.
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_aod"));
        for a in &args[1..] {
            cmd.arg(if a == "%i" { "arm" } else { a });
        }
        let out = cmd.arg("--help").output().unwrap();
        assert!(
            out.status.success(),
            "{unit}: {:?}: {}",
            args,
            String::from_utf8_lossy(&out.stderr)
        );
        if let Some(i) = args.iter().position(|a| a == "--config") {
            let path = &args[i + 1];
            assert!(path.starts_with("/etc/aod/config/"), "{unit}: {path}");
            let name = path.trim_start_matches("/etc/aod/config/");
            assert!(
                Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("config")
                    .join(name)
                    .is_file(),
                "{unit}: config/{name} does not exist"
            );
        }
    }
    for unit in ["aod.service", "aod-stage@.service"] {
        let text = std::fs::read_to_string(deploy().join("systemd").join(unit)).unwrap();
        assert!(text.contains("\nRemoveIPC=no\n"), "{unit}");
        assert!(text.contains("\nPrivateTmp=no\n"), "{unit}");
    }
}
