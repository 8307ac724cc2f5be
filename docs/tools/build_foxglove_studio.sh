#!/usr/bin/env bash
# Builds the web app of Foxglove Studio 1.86.0, the last open-source (MPL-2.0) release, into
# $FOXGLOVE_WORK/src/web/.webpack, for docs/tools/foxglove_screenshot.mjs. A documentation
# command, not part of capturekit's build or tests. See docs/tools/README.md.
#
#   STUDIO_GIT_DIR=... COMLINK_GIT_DIR=... nice -n 19 bash docs/tools/build_foxglove_studio.sh
#
# STUDIO_GIT_DIR: a git directory holding foxglove/studio's history up to STUDIO_COMMIT (the
#   repository foxglove/studio itself now holds a README only; forks that kept the history, e.g.
#   lichtblick-suite/lichtblick or o16s/foxglove-opensource, have the same commit ids).
# COMLINK_GIT_DIR: a git directory of foxglove/comlink (Studio pins that fork by commit).
# Needs git, node >= 16, npm with a reachable registry; about 1.5 GB of disk.
set -euo pipefail

STUDIO_COMMIT=9dc1f53de4e8a4c747d2c88cbd7a276683b00fc0  # "Release v1.86.0", 2024-01-31
COMLINK_COMMIT=9181fa505671b35b1e66e0a8361a6fc1bdd03307 # pinned in Studio's package.json files
YARN_VERSION=3.6.3                                       # Studio's packageManager
WORK=${FOXGLOVE_WORK:-/tmp/foxglove}
: "${STUDIO_GIT_DIR:?set STUDIO_GIT_DIR to a git directory with the history of foxglove/studio}"
: "${COMLINK_GIT_DIR:?set COMLINK_GIT_DIR to a git directory of foxglove/comlink}"
REGISTRY=$(npm config get registry)
SRC=$WORK/src
mkdir -p "$WORK/npm"

echo "== Studio source at $STUDIO_COMMIT"
rm -rf "$SRC" && mkdir -p "$SRC"
git --git-dir="$STUDIO_GIT_DIR" archive "$STUDIO_COMMIT" | tar -x -C "$SRC"

echo "== comlink at $COMLINK_COMMIT, built with its own rollup config"
rm -rf "$WORK/comlink" && mkdir -p "$WORK/comlink"
git --git-dir="$COMLINK_GIT_DIR" archive "$COMLINK_COMMIT" | tar -x -C "$WORK/comlink"
(
  cd "$WORK/comlink"
  # Only the build's tools (the exact versions of its devDependencies), not karma & co.
  node -e '
    const fs = require("fs"); const p = JSON.parse(fs.readFileSync("package.json"));
    const keep = ["@rollup/plugin-terser", "@rollup/plugin-typescript", "rollup", "rimraf", "tslib", "typescript"];
    p.devDependencies = Object.fromEntries(keep.map((k) => [k, p.devDependencies[k]]));
    delete p.scripts.prepack; fs.writeFileSync("package.json", JSON.stringify(p, null, 2));'
  npm install --no-audit --no-fund --ignore-scripts
  npx rollup -c
  npm pack --pack-destination "$WORK/npm"
)
COMLINK_TGZ=$WORK/npm/comlink-4.4.1.tgz

echo "== yarn $YARN_VERSION and the fonts (git-lfs objects, not in a git archive) from npm"
(
  cd "$WORK/npm"
  npm pack "@yarnpkg/cli-dist@$YARN_VERSION" "@ibm/plex-mono@1.1.0" "inter-ui@3.19.3"
  rm -rf fonts && mkdir fonts
  tar -xzf ibm-plex-mono-1.1.0.tgz -C fonts
  tar -xzf inter-ui-3.19.3.tgz -C fonts
  tar -xzf "yarnpkg-cli-dist-$YARN_VERSION.tgz" -C fonts package/bin/yarn.js
  cp fonts/package/bin/yarn.js "yarn-$YARN_VERSION.cjs"
)
ASSETS=$SRC/packages/studio-base/src/styles/assets
for style in Regular Italic Bold BoldItalic; do
  dest=PlexMono-$style.woff2
  [ "$style" = Regular ] && dest=PlexMono.woff2
  cp "$WORK/npm/fonts/package/fonts/complete/woff2/IBMPlexMono-$style.woff2" "$ASSETS/$dest"
done
for style in Regular Italic Medium MediumItalic SemiBold SemiBoldItalic; do
  cp "$WORK/npm/fonts/package/Inter (web latin)/Inter-$style.woff2" "$ASSETS/"
done

echo "== yarn configuration: yarn from npm, the configured registry, no git-lfs plugins"
# .yarn/plugins/*.cjs and yarn itself are git-lfs pointers in a git archive; the plugins
# (interactive-tools, typescript, version, workspace-tools) are not needed to install or build.
cat > "$SRC/.yarnrc.yml" <<EOF
defaultSemverRangePrefix: ""
nodeLinker: node-modules
patchFolder: ./patches
npmRegistryServer: "${REGISTRY%/}"
yarnPath: $WORK/npm/yarn-$YARN_VERSION.cjs
enableTelemetry: false
EOF
# comlink from the tarball built above instead of github:foxglove/comlink#COMLINK_COMMIT
sed -i "s|\"github:foxglove/comlink#$COMLINK_COMMIT\"|\"file:$COMLINK_TGZ\"|" \
  "$SRC"/packages/*/package.json
# The web build's type check (ForkTsCheckerWebpackPlugin) and its source maps only check and
# describe the bundle, they do not change it: left out to spare a 2-core machine.
sed -i 's|prodSourceMap: "source-map"|prodSourceMap: false|' "$SRC/web/webpack.config.ts"
node -e '
  const fs = require("fs"); const f = process.argv[1]; let s = fs.readFileSync(f, "utf8");
  const start = s.indexOf("      new ForkTsCheckerWebpackPlugin({");
  const end = s.indexOf("      }),\n", start) + "      }),\n".length;
  if (start < 0) throw new Error("ForkTsCheckerWebpackPlugin not found");
  fs.writeFileSync(f, s.slice(0, start) + s.slice(end));' "$SRC/packages/studio-base/webpack.ts"

echo "== yarn install (no install scripts: electron, the desktop app, is not built)"
cd "$SRC"
export NODE_OPTIONS=--max-old-space-size=6144
YARN_ENABLE_IMMUTABLE_INSTALLS=false YARN_ENABLE_GLOBAL_CACHE=false \
  node "$WORK/npm/yarn-$YARN_VERSION.cjs" install --mode=skip-build
# yarn gives a file: dependency one copy per workspace that names it; Studio needs one comlink
# (its transfer handlers, e.g. for AbortSignal, are registered on the module's own table).
rm -rf "$SRC"/packages/*/node_modules/comlink

echo "== web:build:prod"
# ts-node compiles the webpack config without the type check (the plugin's options are unused now)
TS_NODE_TRANSPILE_ONLY=true node "$WORK/npm/yarn-$YARN_VERSION.cjs" web:build:prod
ls -la "$SRC/web/.webpack/index.html"
