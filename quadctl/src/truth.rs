//! What the controller's model says the true vehicle does: b(x) of the controller's model
//! evaluated on the plant's true state and its true aerodynamic load, reported beside the b the
//! law used. The one place the simulator's load is handed to the controller's model.

use control_core::model::{self, FlState};
use control_core::{Aero, VehicleParams};
use nalgebra::Vector4;

/// b(x) on the true state and load.
pub fn true_b(params: &VehicleParams, state: &FlState, load: &plant_sim::Aero) -> Vector4<f64> {
    let aero = Aero {
        force: load.force,
        moment: load.moment,
        force_dd: load.force_dd,
    };
    model::b_vector(params, state, &aero)
}
