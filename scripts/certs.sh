#!/usr/bin/env bash
# Certificates for runs across hosts over TLS (README "More than one machine"): one
# certificate authority and one certificate per host, signed by it.
#
#   scripts/certs.sh DIR HOST...
#
# writes DIR/ca.pem and DIR/ca.key (the authority), and DIR/HOST.pem and DIR/HOST.key
# for each HOST. Give every host agent its own pair and the authority's certificate:
#
#   launch host b --listen tls/10.77.1.2:7447 --tls-cert DIR/b.pem --tls-key DIR/b.key --tls-ca DIR/ca.pem
#
# A host whose certificate is not signed by this authority cannot join. An existing
# authority in DIR is reused, so hosts can be added later. Needs openssl.
set -euo pipefail

if [ "$#" -lt 2 ]; then
  sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
command -v openssl >/dev/null || { echo "certs.sh: openssl is missing (apt-get install openssl)" >&2; exit 1; }
dir=$1
shift
mkdir -p "$dir"
umask 077

if [ ! -s "$dir/ca.pem" ] || [ ! -s "$dir/ca.key" ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$dir/ca.key" -out "$dir/ca.pem" -days 3650 -subj "/CN=armada run authority" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    2>/dev/null
fi

for host in "$@"; do
  case "$host" in
    *[!A-Za-z0-9_-]* | "") echo "certs.sh: host name '$host': letters, digits, '-' and '_' only" >&2; exit 1 ;;
  esac
  ext=$(mktemp)
  printf '%s\n' "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature" \
    "extendedKeyUsage=serverAuth,clientAuth" \
    "subjectAltName=DNS:$host" >"$ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout "$dir/$host.key" -out "$dir/$host.csr" -subj "/CN=$host" 2>/dev/null
  openssl x509 -req -in "$dir/$host.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
    -CAcreateserial -out "$dir/$host.pem" -days 3650 -extfile "$ext" 2>/dev/null
  rm -f "$ext" "$dir/$host.csr"
  echo "$dir/$host.pem $dir/$host.key"
done
