//! The real UR client against an in-process mock controller: what the arm stage uses when a
//! pipeline config asks for the UR backend on a mock (`aod run` with no robot).

use super::{MockUrConfig, MockUrController, MockUrHandle};
use aod_stages::arm::{ArmDriver, ArmError, ArmStatus, TcpPose};
use aod_stages::ur::{UrConfig, UrDriver, UrPorts};

/// A [`UrDriver`] connected over loopback to a [`MockUrController`] it owns; the mock lives as
/// long as the driver.
pub struct MockedUrDriver {
    driver: UrDriver,
    mock: MockUrHandle,
}

impl MockedUrDriver {
    /// Starts the mock (at `initial` when given, else at its configured pose) and connects
    /// the client to it: `ur.host` and `ur.ports` are replaced by the mock's address.
    pub fn spawn(
        mock: &MockUrConfig,
        ur: &UrConfig,
        initial: Option<TcpPose>,
    ) -> Result<Self, ArmError> {
        let mut mock_cfg = mock.clone();
        if let Some(p) = initial {
            mock_cfg.initial_pose = p.0;
        }
        let handle = MockUrController::spawn(mock_cfg).map_err(|e| {
            ArmError::Disconnected(format!("cannot start the mock UR controller: {e}"))
        })?;
        let p = handle.ports();
        let mut ur = ur.clone();
        ur.host = mock.bind.to_string();
        ur.ports = UrPorts {
            dashboard: p.dashboard,
            secondary: p.secondary,
            rtde: p.rtde,
        };
        let driver = UrDriver::connect(&ur)?;
        Ok(MockedUrDriver {
            driver,
            mock: handle,
        })
    }

    /// The mock controller (to inject faults or read what it received).
    pub fn mock(&self) -> &MockUrHandle {
        &self.mock
    }

    /// The client.
    pub fn driver(&self) -> &UrDriver {
        &self.driver
    }
}

impl ArmDriver for MockedUrDriver {
    fn move_to(&mut self, target: &TcpPose, seq: u64) -> Result<(), ArmError> {
        self.driver.move_to(target, seq)
    }

    fn poll(&mut self) -> Result<ArmStatus, ArmError> {
        self.driver.poll()
    }
}
