#!/usr/bin/env bash
# make-dev-ca.sh — a DEVELOPMENT certificate authority and certificates for gyro-ident's
# Zenoh deployment (router.json5 / router-tls.json5 / client-*.json5).
#
#   deploy/make-dev-ca.sh [OUT_DIR]            # default: deploy/certs (gitignored)
#   ROUTER_SANS="DNS:hub.example,IP:10.0.0.5" deploy/make-dev-ca.sh /etc/gyro-ident/certs
#
# Writes into OUT_DIR (created, mode 700):
#   ca.pem / ca.key                 the development CA (keep ca.key offline in real use)
#   router.pem / router.key         server certificate, CN=gyro-router,
#                                   SAN = DNS:localhost, IP:127.0.0.1 (+ $ROUTER_SANS)
#   <id>.pem / <id>.key             client certificates, CN=gyro-<id>, for each identity
#                                   sim, estimator, recorder, intruder (+ $EXTRA_IDS)
#   usrpwd.txt                      the router's user/password dictionary (user:password
#                                   lines) with the DEVELOPMENT passwords of client-*.json5
#
# The common names are what the router's access_control subjects match
# (cert_common_names); "intruder" holds a valid certificate and password but no
# permission, for tests. Keys are ECDSA P-256 in PKCS#8 PEM, which rustls (Zenoh's TLS)
# reads. Existing files are overwritten. Requires openssl >= 1.1.1.
set -euo pipefail

OUT="${1:-$(dirname "$0")/certs}"
DAYS="${DAYS:-825}"
IDS="sim estimator recorder intruder ${EXTRA_IDS:-}"
SANS="DNS:localhost,IP:127.0.0.1${ROUTER_SANS:+,$ROUTER_SANS}"

command -v openssl >/dev/null || { echo "make-dev-ca.sh: openssl not found" >&2; exit 2; }
umask 077
mkdir -p "$OUT"
chmod 700 "$OUT"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

# --- CA -------------------------------------------------------------------------------
newkey "$OUT/ca.key"
openssl req -x509 -new -key "$OUT/ca.key" -sha256 -days "$DAYS" \
  -subj "/O=gyro-ident dev/CN=gyro-ident dev CA" \
  -addext "basicConstraints=critical,CA:TRUE" \
  -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -addext "subjectKeyIdentifier=hash" \
  -out "$OUT/ca.pem"

# sign NAME CN EXT_FILE: key + CSR + certificate signed by the CA
sign() {
  local name="$1" cn="$2" ext="$3"
  newkey "$OUT/$name.key"
  openssl req -new -key "$OUT/$name.key" -subj "/O=gyro-ident dev/CN=$cn" \
    -out "$tmp/$name.csr"
  openssl x509 -req -in "$tmp/$name.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca.key" \
    -CAcreateserial -CAserial "$tmp/ca.srl" -sha256 -days "$DAYS" \
    -extfile "$ext" -out "$OUT/$name.pem" 2>/dev/null
}

# --- router (server) ------------------------------------------------------------------
cat >"$tmp/server.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth
subjectAltName=$SANS
authorityKeyIdentifier=keyid
EOF
sign router gyro-router "$tmp/server.ext"

# --- clients, one per identity --------------------------------------------------------
for id in $IDS; do
  cat >"$tmp/$id.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=clientAuth
subjectAltName=DNS:gyro-$id
authorityKeyIdentifier=keyid
EOF
  sign "$id" "gyro-$id" "$tmp/$id.ext"
done

# --- user/password dictionary (development passwords, same as deploy/client-*.json5) --
: >"$OUT/usrpwd.txt"
for id in $IDS; do
  echo "gyro-$id:dev-$id-password" >>"$OUT/usrpwd.txt"
done

chmod 600 "$OUT"/*.key "$OUT/usrpwd.txt"
chmod 644 "$OUT"/*.pem
for f in "$OUT"/*.pem; do
  [ "$(basename "$f")" = ca.pem ] && continue
  openssl verify -CAfile "$OUT/ca.pem" "$f" >/dev/null
done
echo "make-dev-ca.sh: CA, router and client certificates ($IDS) in $OUT"
