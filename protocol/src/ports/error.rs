//! [`ServiceError`], why an instance's service could not be set up: a leaf
//! both the process set-up and the ports return.

use std::path::PathBuf;

/// Why a service could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The instance name is not usable in a service name.
    #[error(
        "ServiceError::InvalidInstance: `{0}`: an instance name is 1 to 64 of A-Z a-z 0-9 _ -"
    )]
    InvalidInstance(String),
    /// Another plant is running on this instance.
    #[error("ServiceError::PlantRunning: another plant is already running on instance `{instance}`: `{holder}` publishes on qrm/{instance}/sensors; stop it or choose another --instance")]
    PlantRunning {
        /// The instance.
        instance: String,
        /// The running plant's publisher name (`qrm-plant pid N`).
        holder: String,
    },
    /// No plant is running on this instance.
    #[error("ServiceError::NoPlant: no plant is running on instance `{0}` (start `qrm plant --instance {0}` first)")]
    NoPlant(String),
    /// The iceoryx2 configuration file given could not be used.
    #[error("ServiceError::IoxConfig: --iox-config {}: {detail}", path.display())]
    IoxConfig {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// This process may not use iceoryx2's folder (another user's plant).
    #[error("ServiceError::Permission: {what}: {detail}")]
    Permission {
        /// What was being done.
        what: String,
        /// Which path, whose, and what to do.
        detail: String,
    },
    /// The plant runs as another user: iceoryx2 0.10 makes every file
    /// owner-only, so the plant could not open this client's connection and
    /// would wait for it (about a second per try) in its step loop.
    #[error("ServiceError::OtherUser: the plant on instance `{instance}` (process {plant_pid}) runs as uid {plant_uid} and this client as uid {my_uid}: iceoryx2 0.10 creates every file owner-only, so the plant could not open this client's connection and would stall waiting for it; run the client as uid {plant_uid}")]
    OtherUser {
        /// The instance.
        instance: String,
        /// The plant's process.
        plant_pid: u32,
        /// Its user.
        plant_uid: u32,
        /// This process's effective user.
        my_uid: u32,
    },
    /// iceoryx2's root folder (or one of its folders) belongs to another
    /// user than this process's and root: that user could delete or plant
    /// the files every service lives by.
    #[error("ServiceError::ForeignRoot: {} belongs to uid {owner} (mode {mode:o}), not to this process's uid {my_uid} nor to root: that user could remove or plant iceoryx2's files under it; remove it (it is made again), or give this process its own iceoryx2 root with --iox-config FILE ([global] root-path)", path.display())]
    ForeignRoot {
        /// The folder.
        path: PathBuf,
        /// Its owner.
        owner: u32,
        /// Its permission bits.
        mode: u32,
        /// This process's effective user.
        my_uid: u32,
    },
    /// Every tuning client slot of the plant's `params` is held: a tuner
    /// cannot connect until one of the holders closes its client.
    #[error("ServiceError::ParamsFull: all {slots} tuning clients of instance `{instance}` are in use, by {holders}: end one of them to tune (`qrm estop` needs none)")]
    ParamsFull {
        /// The instance.
        instance: String,
        /// The number of client slots.
        slots: usize,
        /// The processes holding them.
        holders: String,
    },
    /// An iceoryx2 call failed.
    #[error("ServiceError::Iceoryx: {what}: {detail}")]
    Iceoryx {
        /// What was being done.
        what: String,
        /// iceoryx2's error.
        detail: String,
    },
}
