#!/usr/bin/env bash
# Certificates of footpath's security profile, made locally with openssl (`make certs`).
#
#   deploy/secure/make_certs.sh [OUT_DIR]        (default deploy/secure/certs; FORCE=1 remakes)
#
# OUT_DIR/ca.pem + ca-key.pem   the footpath CA (the only CA routers and clients trust)
# OUT_DIR/<role>.pem + -key.pem one certificate per role, CN = role, signed by the CA:
#                               router sim mapper planner controller monitor cli recorder viz
#                               rogue
# OUT_DIR/other-ca.pem          an unrelated CA, and OUT_DIR/intruder.pem signed by it (CN
#                               "controller": the right name from the wrong authority)
#
# The access-control rules of deploy/secure/router.json5 match clients by their certificate's
# common name, so the CN is the role. Every certificate may serve both ends of a TLS link
# (serverAuth + clientAuth), and carries the names a router is reached by (localhost,
# 127.0.0.1 and the multi-host addresses 10.77.0.1-3), which clients verify on connect. Keys are
# ECDSA P-256 in PKCS#8. The directory is git-ignored: keys never enter the repository.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
OUT="${1:-$HERE/certs}"
ROLES=(router sim mapper planner controller monitor cli recorder viz rogue)
DAYS=825

command -v openssl >/dev/null || { echo "make_certs.sh: openssl is not installed" >&2; exit 1; }

all_present() {
    for f in ca other-ca intruder "${ROLES[@]}"; do
        [[ -s "$OUT/$f.pem" ]] || return 1
    done
}

if [[ "${FORCE:-0}" != 1 ]] && all_present; then
    echo "certificates already in $OUT (FORCE=1 to remake them)"
    exit 0
fi

mkdir -p "$OUT"
chmod 700 "$OUT"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

make_ca() { # name, CN
    key "$OUT/$1-key.pem"
    openssl req -x509 -new -key "$OUT/$1-key.pem" -sha256 -days "$DAYS" -subj "/O=footpath/CN=$2" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out "$OUT/$1.pem"
}

make_leaf() { # name, CN, CA name
    key "$OUT/$1-key.pem"
    openssl req -new -key "$OUT/$1-key.pem" -subj "/O=footpath/CN=$2" -out "$TMP/$1.csr"
    cat >"$TMP/$1.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=DNS:localhost,DNS:$2,IP:127.0.0.1,IP:10.77.0.1,IP:10.77.0.2,IP:10.77.0.3
EOF
    openssl x509 -req -in "$TMP/$1.csr" -CA "$OUT/$3.pem" -CAkey "$OUT/$3-key.pem" \
        -CAcreateserial -CAserial "$TMP/$3.srl" -sha256 -days "$DAYS" \
        -extfile "$TMP/$1.ext" -out "$OUT/$1.pem" 2>/dev/null
}

make_ca ca "footpath CA"
for role in "${ROLES[@]}"; do
    make_leaf "$role" "$role" ca
done
make_ca other-ca "not footpath CA"
make_leaf intruder controller other-ca
chmod 600 "$OUT"/*-key.pem
echo "certificates for ${ROLES[*]} (and an intruder from another CA) written to $OUT"
