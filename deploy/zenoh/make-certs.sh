#!/usr/bin/env bash
# Make the lab's Zenoh certificates: a CA, the router's, the ground station's, an observer's
# and one per vehicle (deploy/ZENOH.md "Certificates"). Identities are the certificates' common
# names, which the router's access control (router.json5) matches:
#
#   morphquad-router            the router (its names: ROUTER_HOST, localhost, 127.0.0.1)
#   morphquad-ground-station    the only identity that may send missions, commands and heartbeats
#   morphquad-observer          may watch (telemetry, events, info) and nothing else
#   morphquad-vehicle-<ID>      a vehicle: publishes its telemetry and answers its queries
#
# usage: deploy/zenoh/make-certs.sh OUTDIR [ROUTER_HOST] [VEHICLE_ID ...]
#        e.g. deploy/zenoh/make-certs.sh /etc/morphquad/zenoh router.lab mq1 mq2
# Keep ca-key.pem offline; copy to each host only its own *.pem, *-key.pem and ca.pem.
set -euo pipefail
out=${1:?usage: make-certs.sh OUTDIR [ROUTER_HOST] [VEHICLE_ID ...]}
host=${2:-router.lab}
shift $(( $# >= 2 ? 2 : $# ))
vehicles=("$@")
[ ${#vehicles[@]} -gt 0 ] || vehicles=(mq1)
days=825
mkdir -p "$out"
cd "$out"
umask 077

if [ ! -f ca-key.pem ]; then
    openssl req -x509 -newkey rsa:2048 -nodes -keyout ca-key.pem -out ca.pem -days 3650 -sha256 \
        -subj "/CN=morphquad-lab-ca" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

issue() {  # issue NAME COMMON_NAME SUBJECT_ALT_NAMES
    local name=$1 cn=$2 san=$3
    openssl req -newkey rsa:2048 -nodes -keyout "$name-key.pem" -out "$name.csr" -subj "/CN=$cn" 2>/dev/null
    printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' \
        "$san" > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -out "$name.pem" -days $days -sha256 \
        -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
    echo "  $name.pem  CN=$cn"
}

echo "certificates in $out (CA: ca.pem):"
issue router morphquad-router "DNS:$host,DNS:localhost,IP:127.0.0.1"
issue groundstation morphquad-ground-station "DNS:morphquad-ground-station"
issue observer morphquad-observer "DNS:morphquad-observer"
for id in "${vehicles[@]}"; do
    issue "vehicle-$id" "morphquad-vehicle-$id" "DNS:morphquad-vehicle-$id"
done
chmod 644 ./*.pem
chmod 600 ./*-key.pem
