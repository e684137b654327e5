//! VDA 5050 vehicles ([`vda5050`]): the adapter, a vehicle-driver process
//! that speaks the iceoryx2 link to the controller and VDA 5050 over MQTT
//! to its vehicles ([`adapter`]), and simulated VDA 5050 vehicles that
//! execute orders with the same integrator and watchdog as the simulated
//! vehicles of [`crate::driver`] ([`vehicles`]).

pub mod adapter;
pub mod vehicles;

use hr_model::map::CoarseMap;
use std::time::Duration;
use vda5050::site::Site;

/// Options both ends share: the broker, the vehicles' names and the
/// site's scale.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct VdaArgs {
    /// MQTT broker.
    #[arg(long, default_value = "127.0.0.1:1883", value_name = "HOST:PORT")]
    pub broker: String,
    /// VDA 5050 `manufacturer` of the vehicles.
    #[arg(long, default_value = "hirad-sim")]
    pub manufacturer: String,
    /// `serialNumber` of AGV i is this prefix followed by i.
    #[arg(long, default_value = "agv-")]
    pub serial_prefix: String,
    /// Side of one grid, metres.
    #[arg(long, default_value_t = 1.0)]
    pub grid_m: f64,
    /// One HR-step, milliseconds (the controller's wall clock).
    #[arg(long, default_value_t = 100)]
    pub step_ms: u64,
}

impl VdaArgs {
    /// The broker's host and port; an error naming the option.
    pub fn broker_addr(&self) -> Result<(String, u16), String> {
        let (h, p) = self
            .broker
            .rsplit_once(':')
            .ok_or_else(|| format!("--broker {:?}: expected HOST:PORT", self.broker))?;
        let port = p.parse::<u16>().map_err(|_| {
            format!(
                "--broker {:?}: port {p:?} is not a number 1..65535",
                self.broker
            )
        })?;
        if h.is_empty() || port == 0 {
            return Err(format!("--broker {:?}: expected HOST:PORT", self.broker));
        }
        Ok((h.to_string(), port))
    }

    /// The HR-step.
    pub fn step(&self) -> Duration {
        Duration::from_millis(self.step_ms.max(1))
    }

    /// The site of `map`.
    pub fn site(&self, map: &CoarseMap) -> Site {
        Site::new(map, self.grid_m, self.step().as_secs_f64())
    }

    /// Serial number of AGV `agv`.
    pub fn serial_of(&self, agv: u32) -> String {
        format!("{}{agv}", self.serial_prefix)
    }

    /// AGV id of a serial number.
    pub fn agv_of(&self, serial: &str) -> Option<u32> {
        serial.strip_prefix(&self.serial_prefix)?.parse().ok()
    }
}

/// A header from `sender` with the next id of `counter`.
pub fn next_header(a: &VdaArgs, serial: &str, counter: &mut u32) -> vda5050::messages::Header {
    let h = vda5050::messages::Header {
        header_id: *counter,
        timestamp: vda5050::messages::timestamp_now(),
        version: vda5050::messages::VERSION.to_string(),
        manufacturer: a.manufacturer.clone(),
        serial_number: serial.to_string(),
    };
    *counter += 1;
    h
}
