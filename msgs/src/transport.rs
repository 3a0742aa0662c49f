//! The iceoryx2 service type of the product: [`RtIpc`], and [`Transport`], the one alias every
//! process, test and bench builds its nodes and ports with.
//!
//! `RtIpc` is `iceoryx2::service::ipc::Service` with one change. Every associated type that
//! decides what lives in shared memory and in files (storages, serializer, name hasher, shared
//! memory, connections, events, monitoring, unique ids) is the same type, so the layout is the
//! same and an `RtIpc` process talks to a plain `ipc::Service` process (tested in
//! `msgs/tests/transport.rs`). Only `ArcThreadSafetyPolicy` — the process-local handle iceoryx2
//! wraps port and sample state in — is [`PooledRc`] instead of `Rc`: iceoryx2 0.10 creates one
//! such handle per loaned sample, and `PooledRc` recycles its block, so publishing in the RT
//! loop makes no heap allocation once the pool is filled at set-up ([`prefill_publisher`],
//! which [`crate::publisher`] calls).

use crate::pooled_rc::PooledRc;
use core::fmt::Debug;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::LoanError;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// The service type of every node and port of the product. Change it here, nowhere else.
pub type Transport = RtIpc;

/// `ipc::Service` with pooled, allocation-free per-sample handles (see the module docs).
///
/// Ports are `!Send`, as with `ipc::Service`:
///
/// ```compile_fail
/// use msgs::iceoryx2::prelude::*;
/// fn need_send<T: Send>(_: T) {}
/// let node = NodeBuilder::new().create::<msgs::RtIpc>().unwrap();
/// let svc = node.service_builder(&"doc/send".try_into().unwrap())
///     .publish_subscribe::<u64>().open_or_create().unwrap();
/// need_send(svc.publisher_builder().create().unwrap());
/// ```
#[derive(Debug, Clone)]
pub struct RtIpc {}

// Keep every type but `ArcThreadSafetyPolicy` identical to iceoryx2-0.10.0/src/service/ipc.rs.
impl iceoryx2::service::Service for RtIpc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PooledRc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

// The internal trait only has default methods (service removal); `#[doc(hidden)] pub`.
impl iceoryx2::service::internal::ServiceInternal<RtIpc> for RtIpc {}

/// Fills the calling thread's pool for `publisher`: loans `loans` samples at once and returns
/// them unsent, so the pool holds a recycled block for every sample that can be on loan at a
/// time. Call it at set-up, on the thread that publishes, with the publisher's
/// `max_loaned_samples`. Nothing is sent. (For a service type other than `RtIpc` it is a
/// harmless loan and return.)
pub fn prefill_publisher<S, M, H>(
    publisher: &Publisher<S, M, H>,
    loans: usize,
) -> Result<(), LoanError>
where
    S: iceoryx2::service::Service,
    M: iceoryx2::prelude::IceoryxSend + ZeroCopySend + Debug + Sized + 'static,
    H: Default + Debug + ZeroCopySend,
{
    let mut held = Vec::with_capacity(loans);
    for _ in 0..loans {
        held.push(publisher.loan_uninit()?);
    }
    drop(held);
    Ok(())
}
