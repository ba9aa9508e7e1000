//! The node processes of the peer cases: `aod-bench-peers node SPEC` plays one node of a
//! case (started by `aod bench`, or by `dora run` for the dora nodes); `aod-bench-peers
//! cleanup` removes the shared-memory segments of Zenoh providers whose processes are gone.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["node", spec] => aod_bench_peers::node_main(spec),
        ["cleanup"] => {
            aod_bench_peers::cleanup();
            Ok(())
        }
        _ => {
            eprintln!("usage: aod-bench-peers node SPEC | aod-bench-peers cleanup");
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aod-bench-peers: {e}");
            ExitCode::FAILURE
        }
    }
}
