#!/usr/bin/env bash
# An SROS2 keystore made with openssl alone, in the layout `ros2 security create_keystore` and
# `create_enclave` write, for machines without the ros2 CLI:
#   KEYSTORE/public/ca.cert.pem           one CA for identities and permissions (as ros2 security)
#   KEYSTORE/private/ca.key.pem
#   KEYSTORE/enclaves/governance.{xml,p7s}
#   KEYSTORE/enclaves/NAME/{cert,key,identity_ca.cert,permissions_ca.cert}.pem,
#                          governance.p7s, permissions.{xml,p7s}
# Each enclave's certificate has subject CN=NAME and may publish and subscribe every topic on
# domains 0-230 (what create_enclave grants without a policy). The governance document asks
# for authentication, join access control and encryption of discovery, liveliness and data.
#
#   bash scripts/sros2-keystore.sh KEYSTORE /ENCLAVE [/ENCLAVE ...]
# An existing KEYSTORE keeps its CA; enclaves are added or rewritten.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $0 KEYSTORE /ENCLAVE [/ENCLAVE ...]" >&2
  exit 2
fi
keystore=$1
shift
command -v openssl >/dev/null || { echo "error: openssl not found (apt-get install openssl)" >&2; exit 1; }
mkdir -p "$keystore/public" "$keystore/private" "$keystore/enclaves"
cd "$keystore"
days=3650
newkey() { # P-256, PKCS#8 unencrypted, as ros2 security writes (RustDDS reads no SEC1 keys)
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1"
}
if [ ! -f private/ca.key.pem ]; then
  newkey private/ca.key.pem
  openssl req -new -x509 -sha256 -key private/ca.key.pem -out public/ca.cert.pem -days "$days" \
    -subj "/CN=sros2CA"
fi
ln -sf ca.cert.pem public/identity_ca.cert.pem
ln -sf ca.cert.pem public/permissions_ca.cert.pem
ln -sf ca.key.pem private/identity_ca.key.pem
ln -sf ca.key.pem private/permissions_ca.key.pem

sign() { # S/MIME, as the DDS Security plugins read governance and permissions
  openssl smime -sign -text -in "$1" -out "$2" -signer public/permissions_ca.cert.pem \
    -inkey private/permissions_ca.key.pem
}

cat >enclaves/governance.xml <<'EOF'
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>0</min><max>230</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>SIGN</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
EOF
sign enclaves/governance.xml enclaves/governance.p7s

for name in "$@"; do
  case $name in /*) ;; *) echo "error: enclave $name must start with /" >&2; exit 1 ;; esac
  dir=enclaves${name}
  mkdir -p "$dir"
  # openssl -subj separates fields with /, so the name's slashes are escaped.
  newkey "$dir/key.pem"
  openssl req -new -sha256 -key "$dir/key.pem" -out "$dir/req.pem" -subj "/CN=${name//\//\\/}"
  openssl x509 -req -sha256 -in "$dir/req.pem" -CA public/identity_ca.cert.pem \
    -CAkey private/identity_ca.key.pem -set_serial "0x$(openssl rand -hex 8)" -out "$dir/cert.pem" -days "$days" 2>/dev/null
  rm "$dir/req.pem"
  cp public/identity_ca.cert.pem "$dir/identity_ca.cert.pem"
  cp public/permissions_ca.cert.pem "$dir/permissions_ca.cert.pem"
  cp enclaves/governance.p7s "$dir/governance.p7s"
  not_before=$(date -u -d '-1 day' +%Y-%m-%dT%H:%M:%S)
  not_after=$(date -u -d "+$days days" +%Y-%m-%dT%H:%M:%S)
  cat >"$dir/permissions.xml" <<EOF
<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="${name}">
      <subject_name>CN=${name}</subject_name>
      <validity><not_before>${not_before}</not_before><not_after>${not_after}</not_after></validity>
      <allow_rule>
        <domains><id_range><min>0</min><max>230</max></id_range></domains>
        <publish><topics><topic>*</topic></topics></publish>
        <subscribe><topics><topic>*</topic></topics></subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
EOF
  sign "$dir/permissions.xml" "$dir/permissions.p7s"
done
