// Reads MCAP files with @mcap/core's McapIndexedReader (what Foxglove and Lichtblick use for
// indexed files: it seeks through the summary's chunk indexes and each chunk's message indexes)
// and McapStreamReader (one pass from the start), and prints, per file, one JSON line with what
// each reader saw, so that tests/test_mcap_readers.py can compare it with the python reader.
//
//   node tools/mcapjs/read.mjs FILE.mcap [...]     (npm ci --prefix tools/mcapjs first)
//
// A reader that throws is reported as {"error": "..."} for that reader; the exit code is 1 if
// any did. Every message's payload is decoded as JSON (the channels are JSON): a payload that
// does not parse counts in "bad_json".
import { open, readFile } from "node:fs/promises";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const decoder = new TextDecoder();

function tally(counts, topic) {
  counts[topic] = (counts[topic] ?? 0) + 1;
}

function parses(data) {
  try {
    JSON.parse(decoder.decode(data));
    return true;
  } catch {
    return false;
  }
}

async function indexed(path, decompressHandlers) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers,
    });
    const counts = {};
    let messages = 0;
    let badJson = 0;
    let lastLogTime = -1n;
    let outOfOrder = 0;
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      messages += 1;
      tally(counts, reader.channelsById.get(msg.channelId).topic);
      if (!parses(msg.data)) badJson += 1;
      if (msg.logTime < lastLogTime) outOfOrder += 1;
      lastLogTime = msg.logTime;
    }
    let metadata = 0;
    for await (const _ of reader.readMetadata()) metadata += 1;
    let attachments = 0;
    for await (const _ of reader.readAttachments({ validateCrcs: true })) attachments += 1;
    const st = reader.statistics;
    return {
      schemas: reader.schemasById.size,
      channels: reader.channelsById.size,
      chunks: reader.chunkIndexes.length,
      chunks_with_message_indexes: reader.chunkIndexes.filter((c) => c.messageIndexLength > 0n).length,
      messages,
      statistics_messages: st ? Number(st.messageCount) : null,
      topics: counts,
      metadata,
      attachments,
      bad_json: badJson,
      out_of_order: outOfOrder,
    };
  } finally {
    await handle.close();
  }
}

async function stream(path, decompressHandlers) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(await readFile(path));
  const schemas = new Set();
  const channels = new Map();
  const counts = {};
  let messages = 0;
  let badJson = 0;
  let messageIndexes = 0;
  let metadata = 0;
  let attachments = 0;
  for (let rec; (rec = reader.nextRecord()) !== undefined; ) {
    switch (rec.type) {
      case "Schema":
        schemas.add(rec.id);
        break;
      case "Channel":
        channels.set(rec.id, rec.topic);
        break;
      case "Message":
        messages += 1;
        tally(counts, channels.get(rec.channelId));
        if (!parses(rec.data)) badJson += 1;
        break;
      case "MessageIndex":
        messageIndexes += 1;
        break;
      case "Metadata":
        metadata += 1;
        break;
      case "Attachment":
        attachments += 1;
        break;
      default:
        break;
    }
  }
  return {
    done: reader.done(),
    schemas: schemas.size,
    channels: channels.size,
    messages,
    topics: counts,
    message_indexes: messageIndexes,
    metadata,
    attachments,
    bad_json: badJson,
  };
}

async function attempt(fn) {
  try {
    return await fn();
  } catch (e) {
    return { error: String(e && e.message ? e.message : e) };
  }
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node read.mjs FILE.mcap [...]");
  process.exit(2);
}
const decompressHandlers = await loadDecompressHandlers();
let failed = false;
for (const file of files) {
  const out = {
    file,
    indexed: await attempt(() => indexed(file, decompressHandlers)),
    stream: await attempt(() => stream(file, decompressHandlers)),
  };
  failed ||= "error" in out.indexed || "error" in out.stream;
  console.log(JSON.stringify(out));
}
process.exit(failed ? 1 : 0);
