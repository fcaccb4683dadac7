// Decode protobuf messages with the schema their recording carries, as Foxglove does, and
// print them as the JSON of @foxglove/schemas' JSON Schemas (time as {sec, nsec}), with those
// schemas:  node decode_foxglove.cjs IN.json OUT.json
// IN: {"schemas": {name: base64 FileDescriptorSet}, "messages": [[schema name, base64], ...]}
const fs = require("fs");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const jsonschemas = require("@foxglove/schemas/jsonschema");

const input = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
const types = {};
for (const [name, data] of Object.entries(input.schemas)) {
  const root = protobuf.Root.fromDescriptor(
    descriptor.FileDescriptorSet.decode(Buffer.from(data, "base64")));
  types[name] = root.lookupType(name);
}
function toJson(type, obj) {
  const out = {};
  for (const field of type.fieldsArray) {
    field.resolve();
    const value = obj[field.name];
    const conv = (v) => {
      if (field.resolvedType instanceof protobuf.Type) {
        v = v ?? {}; // an unset message field: its defaults
        const full = field.resolvedType.fullName;
        if (full === ".google.protobuf.Timestamp" || full === ".google.protobuf.Duration") {
          return { sec: Number(v.seconds ?? 0), nsec: Number(v.nanos ?? 0) };
        }
        return toJson(field.resolvedType, v);
      }
      return v;
    };
    if (field.repeated) out[field.name] = (value ?? []).map(conv);
    else if (field.resolvedType instanceof protobuf.Type || value !== undefined) {
      out[field.name] = conv(value);
    }
  }
  return out;
}
const decoded = input.messages.map(([name, data]) => {
  const type = types[name];
  const obj = type.toObject(type.decode(Buffer.from(data, "base64")),
    { longs: Number, enums: Number, bytes: String, defaults: true, arrays: true });
  return [name, toJson(type, obj)];
});
const schemas = {};
for (const name of Object.keys(input.schemas)) schemas[name] = jsonschemas[name.split(".")[1]];
fs.writeFileSync(process.argv[3], JSON.stringify({ schemas, decoded }));
