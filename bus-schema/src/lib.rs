//! Everything that crosses the D2A zenoh bus: validated ids, key expressions, message types and the one codec.
//!
//! Processes never format a key or call bincode themselves: they go through [`keys::RunKeys`] and
//! [`codec`], so a message that arrives is always size-checked, version-checked and fully consumed.

pub mod acl;
pub mod bus;
pub mod codec;
pub mod credentials;
pub mod ids;
pub mod keys;
pub mod limits;
pub mod messages;
pub mod process;

pub use bus::{
    client_config, decode_sample, live_gm_instances, open_client, open_client_secure, open_client_within, open_router,
    open_router_secure, publish, query_gm, BusError, ClientSecurity, FromGm, RouterSecurity, RouterTls,
};
pub use codec::{decode, decode_to_json, encode, DecodeError, WireMessage, MAX_MESSAGE_BYTES, SCHEMA_VERSION};
pub use ids::{ActionId, IdError, InstanceId, ParticipantName, Role, RunId};
pub use keys::RunKeys;
pub use messages::*;
