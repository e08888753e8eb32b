//! RustDDS glue (feature `go2`): serializer adapters over [`super::cdr`], the QoS the driver
//! uses, and participant construction on a named network interface.

use std::marker::PhantomData;

use minav_core::{Error, Result};
use rustdds::bytes::Bytes;
use rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter};
use rustdds::policy::{History, Reliability};
use rustdds::{DomainParticipant, DomainParticipantBuilder, QosPolicies, QosPolicyBuilder, RepresentationIdentifier};

use super::cdr::{CdrType, DecodeError, Encoding};

fn encoding_of(id: RepresentationIdentifier) -> Option<Encoding> {
    Encoding::from_id(id.to_bytes())
}

/// The encapsulations the adapters read.
pub const READABLE: [RepresentationIdentifier; 4] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::XCDR2_LE,
    RepresentationIdentifier::XCDR2_BE,
];

/// Writes XCDR1 little-endian (what Unitree's SDKs send) and reads
/// XCDR1 or XCDR2 in either byte order.
#[derive(Debug)]
pub struct Xcdr1<D>(PhantomData<D>);

/// Writes XCDR2 little-endian and reads all four encapsulations: for fakes that check a
/// reader copes with XCDR2.
#[derive(Debug)]
pub struct Xcdr2<D>(PhantomData<D>);

/// The decoder both adapters use.
#[derive(Debug)]
pub struct CdrDecoder<D>(PhantomData<D>);

impl<D> Clone for CdrDecoder<D> {
    fn clone(&self) -> Self {
        Self(PhantomData)
    }
}

impl<'de, D: CdrType> Decode<'de, D> for CdrDecoder<D> {
    type Error = DecodeError;

    fn decode_bytes(self, input: &'de [u8], encoding: RepresentationIdentifier) -> std::result::Result<D, DecodeError> {
        let enc = encoding_of(encoding).ok_or_else(|| DecodeError {
            type_name: D::TYPE_NAME,
            reason: format!("unsupported encapsulation {:02x?}", encoding.to_bytes()),
            offset: 0,
        })?;
        D::from_payload(input, enc)
    }
}

macro_rules! adapter {
    ($name:ident, $out:expr, $enc:expr) => {
        impl<D: CdrType> DeserializerAdapter<D> for $name<D> {
            type Error = DecodeError;
            type Decoded = D;

            fn supported_encodings() -> &'static [RepresentationIdentifier] {
                &READABLE
            }

            fn transform_decoded(decoded: D) -> D {
                decoded
            }
        }

        impl<D: CdrType> DefaultDecoder<D> for $name<D> {
            type Decoder = CdrDecoder<D>;
            const DECODER: CdrDecoder<D> = CdrDecoder(PhantomData);
        }

        impl<D: CdrType> SerializerAdapter<D> for $name<D> {
            type Error = std::convert::Infallible;

            fn output_encoding() -> RepresentationIdentifier {
                $out
            }

            fn to_bytes(value: &D) -> std::result::Result<Bytes, Self::Error> {
                Ok(Bytes::from(value.to_payload($enc)))
            }
        }
    };
}

adapter!(Xcdr1, RepresentationIdentifier::CDR_LE, Encoding::Xcdr1Le);
adapter!(Xcdr2, RepresentationIdentifier::XCDR2_LE, Encoding::Xcdr2Le);

/// Reader QoS: best effort, keep the last `depth` samples (matches both
/// writer kinds).
pub fn reader_qos(depth: i32) -> QosPolicies {
    QosPolicyBuilder::new().reliability(Reliability::BestEffort).history(History::KeepLast { depth }).build()
}

/// Writer QoS: reliable (matches best-effort and reliable readers), keep last `depth`.
pub fn writer_qos(depth: i32) -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::Reliable { max_blocking_time: rustdds::Duration::from_millis(100) })
        .history(History::KeepLast { depth })
        .build()
}

/// The IPv4 addresses of the network interface named `iface` (`eth0`, `enp3s0`, `lo`).
///
/// # Errors
///
/// [`Error::Robot`] naming the interface and listing the ones that exist.
pub fn interface_addresses(iface: &str) -> Result<Vec<std::net::IpAddr>> {
    let all = netdev::get_interfaces();
    let Some(i) = all.iter().find(|i| i.name == iface) else {
        let names: Vec<&str> = all.iter().map(|i| i.name.as_str()).collect();
        return Err(Error::Robot(format!("no network interface named {iface} (found: {})", names.join(", "))));
    };
    let addrs: Vec<std::net::IpAddr> = i.ipv4.iter().map(|n| std::net::IpAddr::V4(n.addr())).collect();
    if addrs.is_empty() {
        return Err(Error::Robot(format!(
            "network interface {iface} has no IPv4 address (the Go2 convention is 192.168.123.99/24 on the wired NIC)"
        )));
    }
    Ok(addrs)
}

/// A participant on `domain`, limited to `iface`'s addresses when given.
///
/// # Errors
///
/// [`Error::Robot`] when the interface is unknown or RustDDS cannot create the participant.
pub fn participant(domain: u16, iface: Option<&str>) -> Result<DomainParticipant> {
    let mut b = DomainParticipantBuilder::new(domain);
    if let Some(iface) = iface {
        b = b.with_only_networks(interface_addresses(iface)?);
    }
    b.build().map_err(|e| Error::Robot(format!("cannot join DDS domain {domain}: {e:?}")))
}
