#!/bin/sh
# Throwaway certificates for a swarm over TLS / mutual TLS, made with openssl.
#
#   ./make-certs.sh [DIR] [NAME...]
#
# DIR (default: certs, beside this script when run from here) gets a certificate
# authority (ca.pem, ca-key.pem), a router certificate (router.pem, router-key.pem,
# valid for localhost, 127.0.0.1 and $SWARM_ROUTER_HOSTS) and one client certificate
# per NAME (NAME.pem, NAME-key.pem, common name NAME; default: member viewer bridge coordinator world robot). The
# common name is what access control matches (subjects' cert_common_names).
# For testing and trying only: the keys are unencrypted and the CA lives 30 days.
set -eu
dir=${1:-certs}
[ $# -gt 0 ] && shift
names=${*:-member viewer bridge coordinator world robot}
mkdir -p "$dir"
cd "$dir"
days=30
openssl req -x509 -newkey rsa:2048 -nodes -sha256 -days "$days" -subj "/CN=swarm test CA" \
    -keyout ca-key.pem -out ca.pem 2>/dev/null
sans="DNS:localhost,IP:127.0.0.1"
for host in ${SWARM_ROUTER_HOSTS:-}; do
    case "$host" in *[!0-9.]*) sans="$sans,DNS:$host" ;; *) sans="$sans,IP:$host" ;; esac
done
sign() {  # sign NAME SUBJECT_ALT_NAMES
    openssl req -newkey rsa:2048 -nodes -sha256 -subj "/CN=$1" -keyout "$1-key.pem" -out "$1.csr" 2>/dev/null
    printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n' "$2" > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" -sha256 \
        -extfile "$1.ext" -out "$1.pem" 2>/dev/null
    rm -f "$1.csr" "$1.ext"
}
sign router "$sans"
for name in $names; do
    sign "$name" "DNS:$name"
done
rm -f ca.srl
echo "certificates in $(pwd): ca.pem router.pem $(for n in $names; do printf '%s.pem ' "$n"; done)"
