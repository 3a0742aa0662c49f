//! Helpers shared by the cross-crate tests: the controller's model and the simulator's physics
//! are separate code, and these hand one's parameters to the other so a test can hold them
//! against each other.

use control_core::{Aero, VehicleParams};
use plant_sim::Airframe;

/// The plant's airframe with the same numbers as the controller's nominal model.
pub fn airframe_of(p: &VehicleParams) -> Airframe {
    Airframe {
        mass: p.mass,
        ix: p.ix,
        iy: p.iy,
        iz: p.iz,
        d: p.d,
        mu: p.mu,
        g: p.g,
        f_max: p.f_max,
    }
}

/// The plant's aerodynamic load with the same numbers as the model's.
pub fn load_of(a: &Aero) -> plant_sim::Aero {
    plant_sim::Aero {
        force: a.force,
        moment: a.moment,
        force_dd: a.force_dd,
    }
}
