#!/bin/sh
# Make a private CA and the certificates of a tmaze deployment (see docs/DEPLOY.md):
#   ca.crt / ca.key                   the certificate authority (keep ca.key offline)
#   router.crt / router.key           the router; valid for every name and IP given
#   coordinator.crt / .key            the coordinator's client certificate (CN=coordinator)
#   worker.crt / worker.key           the workers' client certificate (CN=worker)
#   monitor.crt / monitor.key         `coordinator status` only (CN=monitor): reads the status, nothing else
#
#   sh deploy/tls/make-certs.sh [OUT_DIR] [ROUTER_NAME_OR_IP ...]
#   sh deploy/tls/make-certs.sh deploy/tls/certs zenohd router.example.org 10.0.0.5
#
# OUT_DIR defaults to deploy/tls/certs; the router names default to localhost, zenohd and
# 127.0.0.1.  A client checks that the host it connects to (tls/HOST:7447) is one of them.
set -eu
OUT=${1:-deploy/tls/certs}
[ $# -gt 0 ] && shift
[ $# -gt 0 ] || set -- localhost zenohd 127.0.0.1
DAYS=${DAYS:-825}
mkdir -p "$OUT"
cd "$OUT"

SAN=""
for n in "$@"; do
    case "$n" in
        *:*) entry="IP:$n" ;;  # IPv6 address
        *[!0-9.]*) entry="DNS:$n" ;;  # not a dotted IPv4 address: a host name
        *) entry="IP:$n" ;;
    esac
    SAN="${SAN:+$SAN,}$entry"
done

# 1. the CA: a self-signed certificate allowed to sign others
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout ca.key -out ca.crt -days 3650 -subj "/CN=tmaze-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"

# 2. one key and CA-signed certificate per role: NAME EXTENDED_KEY_USAGE [SUBJECT_ALT_NAMES]
sign() {
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$1.key" -out "$1.csr" -subj "/CN=$1"
    {
        echo "basicConstraints=CA:FALSE"
        echo "keyUsage=critical,digitalSignature,keyEncipherment"
        echo "extendedKeyUsage=$2"
        [ -z "${3:-}" ] || echo "subjectAltName=$3"
    } > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA ca.crt -CAkey ca.key -CAcreateserial \
        -out "$1.crt" -days "$DAYS" -extfile "$1.ext"
    rm -f "$1.csr" "$1.ext"
}
sign router serverAuth,clientAuth "$SAN"
sign coordinator clientAuth
sign worker clientAuth
sign monitor clientAuth
chmod 600 ./*.key
echo "certificates in $OUT (router names: $SAN)" >&2
