#!/bin/sh
# Replays hw/README.md §3 (the Pi install) in a Debian 12 arm64 root under qemu-user, as root on an
# x86 Debian: debootstrap, then the section's commands as written, run inside the root.
# No Raspberry Pi OS repository is reached: python3-picamera2 is left out of the apt line and a stub
# (module and metadata, where apt would put them) stands in for it. About 30 minutes.
#   sudo sh hw/replay-pi-install.sh [ROOT]        (default /tmp/arm64root; a second run reuses it)
set -eu
ROOT=${1:-/tmp/arm64root}
SRC=$(cd "$(dirname "$0")/.." && pwd)
apt-get install -y -qq debootstrap qemu-user-static >/dev/null
if [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then  # run arm64 binaries through qemu
    mountpoint -q /proc/sys/fs/binfmt_misc || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
    cat /usr/lib/binfmt.d/qemu-aarch64.conf > /proc/sys/fs/binfmt_misc/register
fi
[ -x "$ROOT/usr/bin/apt-get" ] || debootstrap --arch=arm64 --variant=minbase bookworm "$ROOT" http://deb.debian.org/debian
mkdir -p "$ROOT/src" && rm -rf "$ROOT/src/movitd" && cp -r "$SRC" "$ROOT/src/movitd" && rm -rf "$ROOT/src/movitd/.venv"
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"
grep -q "$(hostname)" "$ROOT/etc/hosts" || echo "127.0.1.1 $(hostname)" >> "$ROOT/etc/hosts"  # sudo resolves it
CERT=$(python3 -c "import configparser as c; p = c.ConfigParser(); p.read('/etc/pip.conf'); print(p.get('global', 'cert', fallback=''))")
if [ -n "$CERT" ]; then  # the host's pip trusts its own CA bundle (a TLS-inspecting proxy): so must the root's
    cp "$CERT" "$ROOT/etc/host-ca.crt" && printf '[global]\ncert = /etc/host-ca.crt\n' > "$ROOT/etc/pip.conf"
fi
IN="env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root DEBIAN_FRONTEND=noninteractive chroot $ROOT"  # none of the host's env
for d in proc sys dev; do mountpoint -q "$ROOT/$d" || mount --bind "/$d" "$ROOT/$d"; done
# the commands of hw/README.md §3's first code block, with /path/to/movitd -> /src/movitd
python3 - "$SRC/hw/README.md" > "$ROOT/pi-install.sh" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
section = text[text.index("## 3. Python, picamera2 and movitd"):text.index("## 4.")]
block = re.search(r"```\n(.*?)```", section, re.S).group(1)
print("set -ex")
print(block.replace("python3-picamera2 ", "").replace("/path/to/movitd", "/src/movitd"))
PY
cat > "$ROOT/stub-picamera2.sh" <<'SH'
set -e
apt-get update -qq && apt-get install -y -qq --no-install-recommends sudo >/dev/null
d=/usr/lib/python3/dist-packages
mkdir -p $d/picamera2 $d/picamera2-0.3.27.dist-info
echo 'raise ImportError("stub: no Raspberry Pi camera stack in this root")' > $d/picamera2/__init__.py
printf 'Metadata-Version: 2.1\nName: picamera2\nVersion: 0.3.27\n' > $d/picamera2-0.3.27.dist-info/METADATA
echo apt > $d/picamera2-0.3.27.dist-info/INSTALLER
SH
$IN sh /stub-picamera2.sh
# picamera2 is a stub here and libcamera absent: the README's check line is run without them
sed -i -e 's/import numpy, picamera2, libcamera, /import numpy, /' -e "s/'picamera2 ok, numpy'/'numpy'/" "$ROOT/pi-install.sh"
$IN sh /pi-install.sh
$IN /opt/movitd/venv/bin/pip list 2>/dev/null | grep -i -E '^(systemd-python|numpy|opencv|picamera2|movitd) '
$IN /opt/movitd/venv/bin/python -c "import movitd.vision._kernels, systemd.journal, cv2; print('movitd, its kernel, systemd and cv2 import')"
